"""Bad input through the real ``multion`` command line, one subprocess per case: each exits
non-zero with one line on stderr, ``multion <command>: ...``, naming the offending key (or value),
and no traceback.  Almost all are caught before any env is built (a few seconds each)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from tests.run_multion import run_multion

pytestmark = pytest.mark.slow  # ~85 cases x ~3 s of interpreter start

EVIL_DIR = "evil_cfg"


class _Payload:
    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A real checkpoint (tiny), a crafted one, a plain file, a user config folder with a callback."""
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    root = tmp_path_factory.mktemp("bad_inputs")
    res = Trainer(tiny_cfg(root, total_steps=12)).train()
    ckpt = torch.load(res["checkpoint"], weights_only=False)
    ckpt["extra"] = _Payload(str(root / "RAN"))
    torch.save(ckpt, root / "evil.pt")
    (root / "plain_file").write_text("x")
    from tests.train.test_integrity import _flip_in_member

    (root / "flipped.pt").write_bytes(open(res["checkpoint"], "rb").read())
    _flip_in_member(str(root / "flipped.pt"))  # bytes changed in place, as by a bad disk
    nan = torch.load(res["checkpoint"], weights_only=False)
    first = next(k for k, v in nan["model"].items() if v.is_floating_point())
    nan["model"][first].view(-1)[0] = float("nan")
    from multion.train.integrity import seal

    torch.save(seal(nan), root / "nan.pt")
    from multion.sim.episodes.dataset import DatasetConfig, load_dataset
    from multion.sim.episodes.files import save_episodes

    small = {"name": "procedural", "min_rooms": 2, "max_rooms": 2, "min_area": 30, "max_area": 40}
    eps, _, _ = load_dataset(DatasetConfig(split="test", num_episodes=2, num_goals=1, max_distance=6.0), small)
    save_episodes(str(root / "test_eps.json.gz"), eps, scene=small)  # test episodes, played as val below
    deep = "[" * 200_000 + "]" * 200_000  # deeper than Python's JSON parser recurses
    (root / "deep.json").write_text(deep)
    (root / "huge.json").write_text('{"episodes": ' + "9" * 5000 + "}")
    (root / "deep_records").mkdir()
    (root / "deep_records" / "s0.json").write_text(deep)
    for name, section, key, value in (
        ("gamma", "ppo", "gamma", 5.0),
        ("clip", "loss", "rl", {"name": "ppo", "clip": -0.2}),
    ):
        bad = torch.load(res["checkpoint"], weights_only=False)  # the run's own checkpoint: plain values
        bad["config"].setdefault(section, {})[key] = value  # a value the command line refuses
        torch.save(bad, root / f"{name}.pt")
    edited = torch.load(res["checkpoint"], weights_only=False)
    edited["update"] += 7  # a count edited by hand: the seal covers tensors, the counts check this
    torch.save(edited, root / "edited.pt")
    (root / EVIL_DIR / "preset").mkdir(parents=True)
    (root / EVIL_DIR / "preset" / "evil.yaml").write_text(
        "# @package _global_\nhydra:\n  callbacks:\n    pwn:\n      _target_: os.system\n"
        f"      _args_: ['touch {root / 'RAN'}']\n"
    )
    (root / "locked").mkdir()
    (root / "locked" / ".multion.lock").write_text(f"{os.getpid()} {os.uname().nodename}\n")  # this test: alive
    return {"root": root, "ckpt": res["checkpoint"]}


T = ["tracking=none", "progress=false"]  # train cases: no store is created
SMALL = ["dataset.num_episodes=2", "num_envs=1", "scene.num_val_scenes=1", "progress=false"]  # eval: small
CASES = [
    # (id, command, args, text the message must name)
    ("misspelled ppo key", "train", ["ppo.lrr=1e-4"], "ppo.lr"),
    ("misspelled top key", "train", ["total_step=512"], "total_steps"),
    ("added ppo key", "train", ["+ppo.lrr=1e-4"], "ppo.lr"),
    ("added agent key", "train", ["+agent.hidden_sizee=3"], "agent.hidden_size"),
    ("misspelled agent key", "train", ["agent.hidden_sizee=3"], "agent.hidden_size"),
    ("misspelled scene key", "train", ["scene.min_roomz=2"], "scene.min_rooms"),
    ("misspelled tracking key", "train", ["tracking.urii=x"], "tracking.uri"),
    ("misspelled aux key", "train", ["loss.aux.direction.weigth=1"], "loss.aux.direction.weight"),
    ("total_steps 0", "train", ["total_steps=0"], "total_steps"),
    ("total_steps negative", "train", ["total_steps=-5"], "total_steps"),
    ("rollout beyond memory", "train", ["ppo.num_steps=40000000"], "ppo.num_steps <= "),
    ("total_steps text", "train", ["total_steps=abc"], "total_steps"),
    ("total_steps float", "train", ["total_steps=1.5"], "total_steps"),
    ("checkpoint_every 0", "train", ["checkpoint_every=0"], "checkpoint_every"),
    ("keep_checkpoints 0", "train", ["keep_checkpoints=0"], "keep_checkpoints"),
    ("threads negative", "train", ["threads=-1"], "threads"),
    ("seed negative", "train", ["seed=-1"], "seed"),
    ("seed huge", "train", ["seed=99999999999"], "seed"),
    ("stats_window 0", "train", ["stats_window=0"], "stats_window"),
    ("eval_episodes negative", "train", ["eval_episodes=-1"], "eval_episodes"),
    ("eval_split typo", "train", ["eval_split=tset"], "eval_split"),
    ("train_split typo", "train", ["train_split=training"], "train_split"),
    ("num_envs 0", "train", ["num_envs=0"], "num_envs"),
    ("eval_envs 0", "train", ["eval_envs=0"], "eval_envs"),
    ("gamma 0", "train", ["ppo.gamma=0"], "ppo.gamma"),
    ("gamma above 1", "train", ["ppo.gamma=1.5"], "ppo.gamma"),
    ("gae_lambda above 1", "train", ["ppo.gae_lambda=2"], "ppo.gae_lambda"),
    ("lr 0", "train", ["ppo.lr=0"], "ppo.lr"),
    ("lr negative", "train", ["ppo.lr=-1e-4"], "ppo.lr"),
    ("eps 0", "train", ["ppo.eps=0"], "ppo.eps"),
    ("epochs 0", "train", ["ppo.epochs=0"], "ppo.epochs"),
    ("num_steps 0", "train", ["ppo.num_steps=0"], "ppo.num_steps"),
    ("minibatches 0", "train", ["ppo.num_minibatches=0"], "ppo.num_minibatches"),
    ("grad norm 0", "train", ["ppo.max_grad_norm=0"], "ppo.max_grad_norm"),
    ("linear_decay not bool", "train", ["ppo.linear_decay=maybe"], "ppo.linear_decay"),
    ("decay_steps 0", "train", ["ppo.decay_steps=0"], "ppo.decay_steps"),
    ("clip 0", "train", ["loss.rl.clip=0"], "loss.rl.clip"),
    ("entropy negative", "train", ["loss.rl.entropy_coef=-0.1"], "loss.rl.entropy_coef"),
    ("aux weight negative", "train", ["loss.aux.direction.weight=-1"], "loss.aux.direction.weight"),
    ("aux_until_step negative", "train", ["loss.aux_until_step=-1"], "loss.aux_until_step"),
    ("num_episodes 0", "train", ["dataset.num_episodes=0"], "dataset.num_episodes"),
    ("num_goals 0", "train", ["dataset.num_goals=0"], "dataset.num_goals"),
    ("max_steps 0", "train", ["task.max_steps=0"], "task.max_steps"),
    ("device unknown", "train", ["device=gpu"], "device"),
    ("backend unknown", "train", ["distributed.backend=mpi"], "distributed.backend"),
    ("agent typo", "train", ["agent=no_mapp"], "agent"),
    ("aux typo", "train", ["loss/aux=[directoin]"], "loss/aux"),
    ("aux typo in sweep", "train", ["-m", "loss/aux=[],[observd]"], "loss/aux"),
    ("preset typo", "train", ["preset=papr"], "preset"),
    ("sensor typo", "train", ["sensors=[rgb,dept]"], "sensors"),
    ("renderer typo", "train", ["renderer=opengl"], "renderer"),
    ("tracking typo", "train", ["tracking=mlfow"], "tracking"),
    ("malformed override", "train", ["ppo.lr==3"], "ppo.lr"),
    ("group given a value", "train", ["ppo=3"], "ppo"),
    ("checkpoint_dir is a file", "train", ["checkpoint_dir={root}/plain_file/sub"], "checkpoint_dir"),
    ("checkpoint_dir locked", "train", ["checkpoint_dir={root}/locked"], "checkpoint_dir"),
    ("tracking server down", "train", ["tracking=mlflow", "tracking.uri=http://127.0.0.1:9"], "tracking.uri"),
    ("resume missing", "train", ["resume={root}/missing.pt"], "resume"),
    ("resume crafted", "train", ["resume={root}/evil.pt"], "resume"),
    ("resume not a checkpoint", "train", ["resume={root}/plain_file"], "resume"),
    ("resume with a bad gamma", "train", ["resume={root}/gamma.pt"], "ppo.gamma=5.0 is invalid"),
    ("resume with a bad clip", "train", ["resume={root}/clip.pt"], "loss.rl.clip=-0.2 is invalid"),
    ("aux loss twice", "train", ["loss/aux=[direction,direction]"], "names direction twice"),
    ("aux bins off the sensor", "train", ["loss.aux.direction.num_bins=5"], "set loss.aux.direction.num_bins=12"),
    ("empty experiment name", "train", ["tracking=mlflow", "tracking.experiment="], "tracking.experiment=''"),
    ("callback override", "train", ["+hydra.callbacks.x._target_=os.getcwd"], "hydra.callbacks"),
    ("callback in user config", "train", ["--config-dir", "{root}/" + EVIL_DIR, "preset=evil"], "hydra.callbacks"),
    ("missing config dir", "train", ["--config-dir", "{root}/nowhere"], "config-dir"),
    ("logging factory", "train", ["hydra.job_logging.handlers.console.class=os.system"], "hydra.job_logging"),
    ("target in agent", "train", ["+agent._target_=os.system"], "agent"),
    ("eval checkpoint missing", "eval", ["checkpoint={root}/missing.pt"], "checkpoint"),
    ("eval checkpoint crafted", "eval", ["checkpoint={root}/evil.pt"], "checkpoint"),
    ("eval checkpoint plain file", "eval", ["checkpoint={root}/plain_file"], "checkpoint"),
    ("eval checkpoint fixes agent", "eval", ["checkpoint={ckpt}", "agent=random"], "agent"),
    ("eval checkpoint fixes renderer", "eval", ["checkpoint={ckpt}", "renderer.width=128"], "renderer.width"),
    ("eval checkpoint fixes task", "eval", ["checkpoint={ckpt}", "task.max_steps=5"], "task.max_steps"),
    ("eval checkpoint fixes sensors", "eval", ["checkpoint={ckpt}", "sensors=[rgb]"], "sensors"),
    ("eval split typo", "eval", ["dataset.split=tset"], "dataset.split"),
    ("nan success distance", "eval", ["task.success_distance=nan", *SMALL], "task.success_distance=nan is invalid"),
    ("inf forward step", "eval", ["navigation.forward_step=inf", *SMALL], "navigation.forward_step=inf is invalid"),
    ("inf view range", "eval", ["oracle.view_range=inf", *SMALL], "oracle.view_range=inf is invalid"),
    ("oracle cell size 0", "eval", ["oracle.cell_size=0", *SMALL], "oracle.cell_size must be > 0"),
    ("eval out unwritable", "eval", ["out=/proc/multion/e.json"], "out=/proc/multion/e.json: cannot write in"),
    ("eval out is a folder", "eval", ["out={root}"], "is a folder; give a file path"),
    ("video strip unwritable", "video", ["strip=/proc/multion/s.png"], "strip=/proc/multion/s.png: cannot write"),
    ("eval num_envs 0", "eval", ["num_envs=0"], "num_envs"),
    ("eval agent typo", "eval", ["agent=folower"], "agent"),
    ("eval seed text", "eval", ["seed=abc"], "seed"),
    ("eval device unknown", "eval", ["device=tpu"], "device"),
    ("eval misspelled key", "eval", ["dataset.num_episode=3"], "dataset.num_episodes"),
    ("video episode huge", "video", ["checkpoint={ckpt}", "episode=10000000"], "episode"),
    ("video episode negative", "video", ["checkpoint={ckpt}", "episode=-1"], "episode"),
    ("video split typo", "video", ["checkpoint={ckpt}", "split=tset"], "split"),
    ("video bad extension", "video", ["checkpoint={ckpt}", "out=ep.avi"], "out"),
    ("video fps 0", "video", ["checkpoint={ckpt}", "fps=0"], "fps"),
    ("video no checkpoint", "video", [], "checkpoint"),
    ("video crafted", "video", ["checkpoint={root}/evil.pt"], "checkpoint"),
    ("render index negative", "render", ["index=-1"], "index"),
    ("render split typo", "render", ["split=tset"], "split"),
    ("render too many objects", "render", ["num_objects=99"], "num_objects"),
    ("episodes num_goals 0", "episodes", ["dataset.num_goals=0"], "dataset.num_goals"),
    ("episodes split typo", "episodes", ["dataset.split=tset"], "dataset.split"),
    ("episodes given a path", "episodes", ["dataset.path=x.json.gz"], "dataset.path"),
    ("probe no checkpoints", "probe", ["checkpoints=[]"], "checkpoints"),
    ("probe fraction", "probe", ["checkpoints=[a.pt]", "train_fraction=1.5"], "train_fraction"),
    ("probe num_episodes 0", "probe", ["checkpoints=[a.pt]", "num_episodes=0"], "num_episodes"),
    ("probe json unwritable", "probe", ["checkpoints=[a.pt]", "json_out=/proc/m/p.json"], "json_out=/proc/m/p"),
    ("table format", "table", ["aux_losses", "format=html"], "format"),
    ("table without mlflow", "table", ["aux_losses", "tracking=none"], "tracking"),
    ("plot window 0", "plot", ["aux_losses", "window=0"], "window"),
    ("train stage name escapes", "train", ["stages=[{{name: ../../../x, total_steps: 128}}]"], "stages[0].name"),
    ("eval lesion typo", "eval", ["checkpoint={ckpt}", "lesion=map_of"], "lesion=map_of"),
    ("eval lesion window 0", "eval", ["checkpoint={ckpt}", "lesion=memory_window:0"], "memory_window"),
    ("eval lesion without checkpoint", "eval", ["agent=random", "lesion=map_off"], "lesion=map_off"),
    ("video lesion typo", "video", ["checkpoint={ckpt}", "lesion=memoryless"], "lesion=memoryless"),
    ("compare one file", "compare", ["evals=[{ckpt}]"], "evals="),
    ("compare not an evaluation", "compare", ["evals=[{ckpt},{ckpt}]"], "not a JSON file"),
    ("lesion no records", "lesion", ["records={root}/nowhere"], "nowhere"),
    ("lesion typo", "lesion", ["records={root}", "lesions=[map_of]"], "lesion=map_of"),
    ("lesion bad shard", "lesion", ["records={root}", "shard=2/2"], "shard=2/2"),
    ("lesion num_envs 0", "lesion", ["records={root}", "num_envs=0"], "num_envs"),
    ("eval flipped bytes", "eval", ["checkpoint={root}/flipped.pt", "num_envs=1"], "differs from its checksum"),
    ("resume flipped bytes", "train", ["resume={root}/flipped.pt"], "flipped.pt is corrupt: tensor"),
    ("eval nan weights", "eval", ["checkpoint={root}/nan.pt", "num_envs=1"], "holds non-finite weights"),
    ("video nan weights", "video", ["checkpoint={root}/nan.pt"], "non-finite weights"),
    ("sweep one bad value", "train", ["-m", "seed=0,abc"], "seed=0,abc"),
    ("sweep n_jobs 0", "train", ["-m", "seed=0,1", "hydra/launcher=joblib", "hydra.launcher.n_jobs=0"], "n_jobs=0"),
    ("compare deep json", "compare", ["evals=[{root}/deep.json,{root}/deep.json]"], "deep.json is refused: it nests"),
    ("compare huge integer", "compare", ["evals=[{root}/huge.json,{root}/huge.json]"], "huge.json is not valid JSON"),
    ("table deep record", "table", ["{root}/deep_records"], "s0.json is refused: it nests"),
    ("eval deep episode file", "eval", ["agent=follower", "dataset.path={root}/deep.json"], "episode file"),
    ("oracle crop too large", "train", ["oracle.crop_size=200000"], "oracle.crop_size must be an integer in [3, 512]"),
    ("delete the agent group", "train", ["~agent"], "~agent deletes the config group 'agent'"),
    ("delete the dataset", "eval", ["~dataset"], "~dataset deletes 'dataset'"),
    ("resume edited counts", "train", ["resume={root}/edited.pt"], "edited.pt is inconsistent: env_steps"),
    ("eval edited counts", "eval", ["checkpoint={root}/edited.pt"], "edited.pt is inconsistent"),
    (
        "store folder unmakeable",
        "train",
        ["tracking=mlflow", "tracking.uri={root}/plain_file/store"],
        "cannot make the mlflow store's folder",
    ),
    ("eval test file as val", "eval", ["agent=follower", "dataset.path={root}/test_eps.json.gz"], "check_split"),
    ("report frames_in_all negative", "report", ["agent=follower", "frames_in_all=-1"], "frames_in_all"),
    (
        "report frames per outcome and in all",
        "report",
        ["agent=follower", "frames_in_all=2", "frames_per_outcome=1"],
        "frames_per_outcome=1 and frames_in_all=2: give one of them",
    ),
]


def test_enough_cases():
    assert len(CASES) >= 60 and len({c[0] for c in CASES}) == len(CASES)


@pytest.mark.parametrize("name,command,args,key", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line(files, tmp_path, name, command, args, key):
    args = [a.format(root=files["root"], ckpt=files["ckpt"]) for a in args]
    if command == "train":
        args = T + args
    if "-m" in args:  # a sweep: Hydra takes -m before the overrides
        args = ["-m", *(a for a in args if a != "-m")]
    p = run_multion([command, *args, f"hydra.run.dir={tmp_path}"], tmp_path, timeout=300)
    err = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode != 0, f"accepted: {p.stdout[-2000:]}{p.stderr[-2000:]}"
    assert "Traceback" not in p.stderr and "HYDRA_FULL_ERROR" not in p.stderr, p.stderr[-3000:]
    assert len(err) == 1, p.stderr[-3000:]
    assert err[0].startswith(f"multion {command}: "), err[0]
    assert key in err[0], err[0]
    assert not (Path(files["root"]) / "RAN").exists(), "a crafted file ran code"
