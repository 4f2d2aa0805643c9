"""Linear probes on the GRU state (the paper's Fig. 4): does the agent's memory encode whether the
target has been seen, its direction and its distance?

``multion probe checkpoints=[a.pt,b.pt]`` rolls out each checkpoint (deterministic actions) on N
episodes of a split, records the GRU output at every step with the three auxiliary labels of that
step, splits the *episodes* (not the steps) into a training and a held-out part, fits one linear
softmax classifier per label on the training part (direction and distance on observed steps
only, as the losses do), and reports held-out accuracy next to the majority-class baseline, with
a confusion matrix per probe as PNG.  Comparing a checkpoint trained with the auxiliary losses to
one trained without shows what the losses put into the state.
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np
import torch

PROBES = {
    "observed": ("observed_label", 2),
    "direction": ("direction_label", None),
    "distance": ("distance_label", None),
}


def collect(
    checkpoint: str,
    split: str,
    num_episodes: int,
    num_envs: int,
    seed: int = 0,
    device: str = "cpu",
    progress: bool = False,
    precision: str = "auto",
) -> Dict[str, np.ndarray]:
    """Roll out ``checkpoint`` on ``num_episodes`` episodes; per step: ``features`` (M, H), the
    labels ``observed``, ``direction``, ``distance`` (M,) and the ``episode`` index (M,)."""
    from tqdm.auto import tqdm

    from multion.sim.envs.env import make_vector_env
    from multion.train.acting import resolve_device
    from multion.train.checkpoint import checkpoint_env_config, load_checkpoint_file, load_policy, to_torch

    ckpt = load_checkpoint_file(checkpoint)
    # the label sensors too, even if the agent trained without them
    env_cfg = checkpoint_env_config(
        ckpt, {"split": split, "num_episodes": int(num_episodes)}, extra_sensors=[key for key, _ in PROBES.values()]
    )
    env = make_vector_env(env_cfg, num_envs=min(num_envs, num_episodes))
    dev = resolve_device(device)
    policy = load_policy(ckpt, env, dev, precision)
    obs, _ = env.reset(seed=seed)
    n = env.num_envs
    state = policy.initial_state(n, dev)
    start = torch.ones(1, n, dtype=torch.bool, device=dev)
    episode = np.arange(n)  # the episode each env plays (unique ids in start order)
    next_id = n
    feats: List[np.ndarray] = []
    labels: Dict[str, List[np.ndarray]] = {k: [] for k in PROBES}
    eps: List[np.ndarray] = []
    done_count = 0
    bar = tqdm(total=num_episodes, desc=f"probe rollout {ckpt['agent_name']}", unit="ep", disable=not progress)
    with torch.no_grad():
        while done_count < num_episodes:
            live = episode < num_episodes  # envs still playing one of the N episodes
            out = policy({k: v.unsqueeze(0) for k, v in to_torch(obs, dev).items()}, state, start)
            state = out.state
            feats.append(out.features[0].cpu().numpy()[live])
            for k, (key, _) in PROBES.items():
                labels[k].append(np.asarray(obs[key]).reshape(n)[live])
            eps.append(episode[live])
            actions = out.logits[0].argmax(-1).cpu().numpy()
            obs, _, term, trunc, _ = env.step(actions)
            done = term | trunc
            finished = int((done & live).sum())
            done_count += finished
            bar.update(finished)
            for i in np.flatnonzero(done):
                episode[i] = next_id
                next_id += 1
            start = torch.as_tensor(done, device=dev).view(1, n)
    bar.close()
    return {
        "features": np.concatenate(feats),
        "episode": np.concatenate(eps),
        **{k: np.concatenate(v).astype(np.int64) for k, v in labels.items()},
    }


def fit_linear_probe(
    x: np.ndarray,
    y: np.ndarray,
    num_classes: int,
    epochs: int = 300,
    lr: float = 0.05,
    weight_decay: float = 1e-4,
    seed: int = 0,
):
    """A softmax classifier on standardised ``x``; returns ``predict(x) -> labels``."""
    g = torch.Generator().manual_seed(seed)
    xt = torch.as_tensor(x, dtype=torch.float32)
    mean, std = xt.mean(0), xt.std(0).clamp_min(1e-6)
    xt = (xt - mean) / std
    yt = torch.as_tensor(y, dtype=torch.long)
    w = (torch.randn(xt.shape[1], num_classes, generator=g) * 0.01).requires_grad_()
    b = torch.zeros(num_classes, requires_grad=True)
    opt = torch.optim.Adam([w, b], lr=lr, weight_decay=weight_decay)
    for _ in range(epochs):
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xt @ w + b, yt)
        loss.backward()
        opt.step()
    w, b = w.detach(), b.detach()

    def predict(x_new: np.ndarray) -> np.ndarray:
        z = (torch.as_tensor(x_new, dtype=torch.float32) - mean) / std
        return (z @ w + b).argmax(1).numpy()

    return predict


def confusion(y_true: np.ndarray, y_pred: np.ndarray, num_classes: int) -> np.ndarray:
    m = np.zeros((num_classes, num_classes), np.int64)
    np.add.at(m, (y_true, y_pred), 1)
    return m


def probe(
    data: Dict[str, np.ndarray],
    train_fraction: float = 0.7,
    seed: int = 0,
    num_classes: Optional[Dict[str, int]] = None,
) -> Dict[str, Dict[str, Any]]:
    """Fit and score the three probes on ``data`` (from ``collect``); split by episode."""
    rng = np.random.default_rng(seed)
    episodes = np.unique(data["episode"])
    rng.shuffle(episodes)
    n_train = max(1, min(len(episodes) - 1, int(round(train_fraction * len(episodes)))))
    train_eps = set(episodes[:n_train].tolist())
    is_train = np.array([e in train_eps for e in data["episode"]])
    results: Dict[str, Dict[str, Any]] = {}
    for name, (_, fixed) in PROBES.items():
        y = data[name]
        mask = np.ones(len(y), bool) if name == "observed" else y >= 0
        k = fixed or (num_classes or {}).get(name) or int(y[mask].max(initial=0)) + 1
        tr, te = mask & is_train, mask & ~is_train
        if tr.sum() == 0 or te.sum() == 0 or len(np.unique(y[tr])) < 2:
            results[name] = {
                "accuracy": float("nan"),
                "baseline": float("nan"),
                "train_steps": int(tr.sum()),
                "test_steps": int(te.sum()),
                "confusion": None,
                "num_classes": k,
            }
            continue
        predict = fit_linear_probe(data["features"][tr], y[tr], k, seed=seed)
        pred = predict(data["features"][te])
        majority = np.bincount(y[tr], minlength=k).argmax()
        results[name] = {
            "accuracy": float((pred == y[te]).mean()),
            "baseline": float((y[te] == majority).mean()),
            "train_steps": int(tr.sum()),
            "test_steps": int(te.sum()),
            "confusion": confusion(y[te], pred, k),
            "num_classes": k,
        }
    return results


def plot_confusions(results: Dict[str, Dict[str, Dict[str, Any]]], out: str) -> str:
    """One row per checkpoint, one column per probe: row-normalised confusion matrices."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(PROBES)
    fig, axes = plt.subplots(len(results), len(names), figsize=(4.2 * len(names), 3.8 * len(results)), squeeze=False)
    for i, (label, res) in enumerate(results.items()):
        for j, name in enumerate(names):
            ax = axes[i][j]
            r = res[name]
            if r["confusion"] is None:
                ax.set_title(f"{name}: not enough data")
                ax.axis("off")
                continue
            m = r["confusion"].astype(float)
            m = m / np.maximum(m.sum(1, keepdims=True), 1)
            ax.imshow(m, vmin=0, vmax=1, cmap="Blues")
            ax.set_title(f"{name}: acc {100 * r['accuracy']:.1f}% (majority {100 * r['baseline']:.1f}%)", fontsize=9)
            ax.set_xlabel("predicted")
            ax.set_ylabel("true")
        axes[i][0].annotate(label, xy=(-0.35, 0.5), xycoords="axes fraction", rotation=90, va="center", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def format_results(results: Dict[str, Dict[str, Dict[str, Any]]], names: Sequence[str] = tuple(PROBES)) -> str:
    head = "| checkpoint | " + " | ".join(f"{n} acc (majority)" for n in names) + " | held-out steps |"
    lines = [head, "|" + "---|" * (len(names) + 2)]
    for label, res in results.items():
        cells = [f"{100 * res[n]['accuracy']:.1f} ({100 * res[n]['baseline']:.1f})" for n in names]
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {res['observed']['test_steps']} |")
    return "\n".join(lines)
