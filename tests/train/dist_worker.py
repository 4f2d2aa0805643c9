"""A rank of a data-parallel test job (run by ``torchrun`` from tests/train/test_distributed.py).

    torchrun --nproc_per_node=2 tests/train/dist_worker.py grad <config.json> <rollout.pt> <out_dir>
    torchrun --nproc_per_node=2 tests/train/dist_worker.py train <config.json> <out_dir> \
        [resume=<ckpt>] [tag=<name>] [stop=<n>]

``grad``: each rank takes its half of a 16-env rollout (envs 8r..8r+7), computes the trainer's
minibatch loss on it and the ranks' averaged gradient, and saves it.  ``train``: the trainer's
own loop; each rank saves its final parameters.
"""

from __future__ import annotations

import json
import os
import sys

import torch
from omegaconf import OmegaConf


def build(cfg_path: str):
    from multion.cli.main import load_plugins
    from multion.train.trainer import Trainer

    load_plugins()
    with open(cfg_path) as f:
        cfg = OmegaConf.create(json.load(f))
    return Trainer(cfg)


def load_rollout_slice(trainer, data, envs: slice) -> None:
    """Fill the trainer's storage with envs ``envs`` of a saved rollout (``rollout_tensors``)."""
    from multion.train.rollout import select_state

    st = trainer.storage
    for k in st.obs:
        st.obs[k].copy_(data["obs"][k][:, envs])
    for key in ("actions", "log_probs", "values", "rewards", "dones", "episode_start"):
        getattr(st, key).copy_(data[key][:, envs])
    idx = torch.arange(data["actions"].shape[1])[envs]
    st._set_state(select_state(data["initial_state"], idx, st.batch_dims))
    st.advantages = data["advantages"][:, envs].clone()
    st.returns = data["returns"][:, envs].clone()


def synced_gradient(trainer, clip: float = 0.2):
    """The gradient of one minibatch holding all of this rank's envs, averaged over ranks."""
    trainer.agent.train()
    mb = next(trainer.storage.recurrent_minibatches(1, trainer.generator))
    total, _ = trainer.minibatch_loss(mb, clip, 0)
    trainer.optimizer.zero_grad(set_to_none=True)
    total.backward()
    loss = trainer.dist.average_gradients(trainer.params, total)
    named = list(trainer.agent.named_parameters()) + [("aux." + n, p) for n, p in trainer.aux_losses.named_parameters()]
    return {n: p.grad.detach().clone() for n, p in named}, loss


def main() -> None:
    mode = sys.argv[1]
    if mode == "grad":
        _, _, cfg_path, data_path, out = sys.argv
        trainer = build(cfg_path)
        rank = trainer.rank
        data = torch.load(data_path, weights_only=False)
        trainer.agent.load_state_dict(data["model"])
        trainer.aux_losses.load_state_dict(data["aux"])
        n = trainer.num_envs
        load_rollout_slice(trainer, data, slice(rank * n, (rank + 1) * n))
        grads, loss = synced_gradient(trainer)
        torch.save({"grads": grads, "loss": loss}, os.path.join(out, f"grad_rank{rank}.pt"))
        # Leave the group before exiting: a rank that exits with gloo's threads still connected to
        # a peer can abort in C++ ("terminate called without an active exception").
        trainer.env.close()
        trainer.dist.barrier()
        trainer.dist.close()
    elif mode == "train":  # train <config.json> <out_dir> [resume=<ckpt>] [tag=<name>] [stop=<updates>]
        cfg_path, out = sys.argv[2], sys.argv[3]
        opts = dict(a.split("=", 1) for a in sys.argv[4:])
        tag = opts.get("tag", "train")
        trainer = build(cfg_path)
        rank = trainer.rank
        before = {k: v.clone() for k, v in trainer.agent.state_dict().items()}
        result = trainer.train(
            resume=opts.get("resume"), stop_after_updates=int(opts["stop"]) if "stop" in opts else None
        )
        torch.save(
            {
                "before": before,
                "after": trainer.agent.state_dict(),
                "update": trainer.update,
                "env_steps": trainer.env_steps,
                "episodes": len(trainer.env.episodes),
                "scenes": sorted({e.scene_id for e in trainer.env.episodes}),
                "history": result["history"],
            },
            os.path.join(out, f"{tag}_rank{rank}.pt"),
        )
    else:
        raise SystemExit(f"unknown mode {mode!r} (grad, train)")


if __name__ == "__main__":
    main()
