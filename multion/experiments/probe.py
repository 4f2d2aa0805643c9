"""Linear probes on the GRU state (the paper's Fig. 4): does the agent's memory encode whether the
target has been seen, its direction and its distance?

``multion probe checkpoints=[a.pt,b.pt]`` rolls out each checkpoint (deterministic actions) on N
episodes of a split, records the GRU output at every step with the three auxiliary labels of that
step, splits the *episodes* (not the steps) into a training and a held-out part, fits one linear
softmax classifier per label on the training part (direction and distance on observed steps
only, as the losses do; its L2 penalty chosen by cross-validation over the training part's
episodes, ``fit_linear_probe``), and reports held-out accuracy next to the majority-class baseline, with
a confusion matrix per probe as PNG.  Comparing a checkpoint trained with the auxiliary losses to
one trained without shows what the losses put into the state.
"""

from __future__ import annotations

import json
import os
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm.auto import tqdm

from multion.core.files import atomic_path, read_format_json
from multion.experiments.contrasts import contrasts, contrasts_markdown
from multion.experiments.records import machine_info, records_as_runs, records_with_weights
from multion.experiments.table import factor_keys, sweep_table, to_markdown
from multion.sim.envs.env import make_vector_env
from multion.train.acting import resolve_device
from multion.train.checkpoint import checkpoint_env_config, load_checkpoint_file, load_policy, to_torch
from multion.train.tracking import git_commit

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


#: L2 strengths the probe chooses from (on standardised features, mean cross-entropy + l2/2 |W|^2).
L2_GRID = (1e-3, 1e-2, 1e-1, 1.0, 10.0)
#: Folds (of whole probe-train episodes) of the cross-validation that picks the L2 strength.
CV_FOLDS = 3


def _fit_softmax(
    x: np.ndarray, y: np.ndarray, num_classes: int, l2: float, start: Optional[np.ndarray] = None, max_iter: int = 100
) -> np.ndarray:
    """The L2-regularised multinomial logistic regression on ``x`` (standardised): its parameters
    ``theta`` (``split_theta`` gives ``W, b``).

    Mean cross-entropy + l2/2 |W|^2 (the bias unpenalised) is convex with a unique optimum for
    l2 > 0; scipy's L-BFGS finds it with the analytic gradient, from zeros or from ``start`` (the
    optimum of a nearby penalty: the same optimum, sooner), so there is no seed.  The products run
    in float32, the optimiser in float64."""
    # lazy: scipy.optimize is heavy, for the fit only
    from scipy.optimize import minimize

    n, d = x.shape
    x32 = np.asarray(x, dtype=np.float32)
    onehot = np.zeros((n, num_classes), np.float32)
    onehot[np.arange(n), y] = 1.0

    def loss_grad(theta: np.ndarray):
        w, b = split_theta(theta.astype(np.float32), d, num_classes)
        z = x32 @ w + b
        z -= z.max(1, keepdims=True)
        logp = z - np.log(np.exp(z).sum(1, keepdims=True))
        err = (np.exp(logp) - onehot) / n  # d(mean CE)/dz
        loss = -float((onehot * logp).sum()) / n + 0.5 * l2 * float((w * w).sum())
        grad = np.concatenate([(x32.T @ err + l2 * w).ravel(), err.sum(0)])
        return loss, grad.astype(np.float64)

    theta = np.zeros(d * num_classes + num_classes) if start is None else start
    return minimize(loss_grad, theta, jac=True, method="L-BFGS-B", options={"maxiter": max_iter}).x


def split_theta(theta: np.ndarray, d: int, num_classes: int):
    """``(W (d, k), b (k,))`` of ``_fit_softmax``'s flat parameters."""
    return theta[: d * num_classes].reshape(d, num_classes), theta[d * num_classes :]


def _scores(x: np.ndarray, theta: np.ndarray, num_classes: int) -> np.ndarray:
    w, b = split_theta(theta, x.shape[1], num_classes)
    return x @ w + b


def choose_l2(x: np.ndarray, y: np.ndarray, groups: np.ndarray, num_classes: int, seed: int = 0) -> float:
    """The strength in ``L2_GRID`` with the best accuracy over ``CV_FOLDS`` folds of whole episodes
    (``groups``: each row's episode), fitted from the strongest to the weakest, each fit starting
    from the previous one's optimum; a tie goes to the stronger.  With fewer than two episodes
    there is nothing to validate on, and the middle of the grid is taken."""
    episodes = np.unique(groups)
    folds = min(CV_FOLDS, len(episodes))
    if folds < 2:
        return L2_GRID[len(L2_GRID) // 2]
    np.random.default_rng(seed).shuffle(episodes)
    fold_of = dict(zip(episodes.tolist(), np.arange(len(episodes)) % folds))
    fold = np.array([fold_of[g] for g in groups.tolist()])
    correct = {l2: 0 for l2 in L2_GRID}
    for f in range(folds):
        fit, val = fold != f, fold == f
        theta = None
        for l2 in sorted(L2_GRID, reverse=True):
            theta = _fit_softmax(x[fit], y[fit], num_classes, l2, start=theta)
            correct[l2] += int((_scores(x[val], theta, num_classes).argmax(1) == y[val]).sum())
    return max(sorted(L2_GRID, reverse=True), key=lambda l2: correct[l2])


def fit_linear_probe(x: np.ndarray, y: np.ndarray, num_classes: int, groups: np.ndarray, seed: int = 0):
    """A linear softmax classifier on standardised ``x``, its L2 strength chosen by cross-validation
    over whole episodes (``choose_l2``; ``groups``: each row's episode): ``(predict, l2)`` with
    ``predict(x) -> labels``.

    The GRU state has hundreds of dimensions and the steps of one episode are strongly correlated,
    so an unregularised fit on a few dozen episodes learns the episodes and falls below the majority
    class on new ones; the validated penalty is what makes held-out accuracy a reading of what the
    state encodes rather than of the fit."""
    x = np.asarray(x, dtype=np.float64)
    mean, std = x.mean(0), np.maximum(x.std(0, ddof=1), 1e-6)
    xs = (x - mean) / std
    y = np.asarray(y, dtype=np.int64)
    l2 = choose_l2(xs, y, np.asarray(groups), num_classes, seed)
    theta = _fit_softmax(xs, y, num_classes, l2)

    def predict(x_new: np.ndarray) -> np.ndarray:
        return _scores((np.asarray(x_new, dtype=np.float64) - mean) / std, theta, num_classes).argmax(1)

    return predict, l2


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
                "l2": None,
            }
            continue
        predict, l2 = fit_linear_probe(data["features"][tr], y[tr], k, data["episode"][tr], seed=seed)
        pred = predict(data["features"][te])
        majority = np.bincount(y[tr], minlength=k).argmax()
        results[name] = {
            "accuracy": float((pred == y[te]).mean()),
            "baseline": float((y[te] == majority).mean()),
            "train_steps": int(tr.sum()),
            "test_steps": int(te.sum()),
            "confusion": confusion(y[te], pred, k),
            "num_classes": k,
            "l2": l2,
        }
    return results


def plot_confusions(results: Dict[str, Dict[str, Dict[str, Any]]], out: str) -> str:
    """One row per checkpoint, one column per probe: row-normalised confusion matrices."""
    # lazy: matplotlib is heavy, and its Agg backend is set before pyplot loads
    import matplotlib

    matplotlib.use("Agg")
    # lazy: pyplot only after matplotlib.use("Agg") above
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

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
            m = np.asarray(r["confusion"], dtype=float)
            m = m / np.maximum(m.sum(1, keepdims=True), 1)
            ax.imshow(m, vmin=0, vmax=1, cmap="Blues")
            for axis in (ax.xaxis, ax.yaxis):  # class indices: whole numbers
                axis.set_major_locator(MaxNLocator(integer=True))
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


def plain_results(res: Dict[str, Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """One checkpoint's ``probe`` results as JSON-safe values (the confusion matrix as lists)."""
    return {
        n: {**{m: v for m, v in r.items() if m != "confusion"}, "confusion": _listed(r["confusion"])}
        for n, r in res.items()
    }


def _listed(m: Optional[np.ndarray]) -> Optional[List[List[int]]]:
    return None if m is None else np.asarray(m).tolist()


# -- the probes of a folder of job records (a grid's weights) -----------------------------------

PROBE_FORMAT = "multion-probe-v1"
#: The probe command's keys that make two probes of one record comparable; a probe file holds them.
PROBE_SETTINGS = ("split", "num_episodes", "num_envs", "train_fraction", "seed", "precision")
#: The columns of a probe table: per probe its held-out accuracy, its majority-class baseline and
#: the accuracy above that baseline.  Each agent's probe reads its own rollouts, so the majority
#: class differs between agents (by 17 points between two NoMaps on 3-ON): the accuracy above it
#: is the figure that compares them.
PROBE_COLUMNS = tuple(f"{name} {kind}" for name in PROBES for kind in ("acc", "majority", "above majority"))


def probe_file_path(out_dir: str, job: str) -> str:
    return os.path.join(out_dir, f"{job}.json")


def read_probe_file(path: str) -> Dict[str, Any]:
    """One probe file, checked: a file that is not one is named with what is wrong."""
    return read_format_json(path, PROBE_FORMAT, "multion probe file")


def probe_records(
    record_dir: str,
    out_dir: str,
    settings: Dict[str, Any],
    device: str = "cpu",
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> Tuple[List[Dict[str, Any]], List[Dict[str, Any]]]:
    """Probe the weights of every record in ``record_dir`` that has them; ``(probe files, records)``.

    Each record's probes go to ``<out_dir>/<job>.json`` (``PROBE_FORMAT``: the record's name,
    factors and weights, ``settings``, the commit, the machine, the wall time and the three probes)
    and its confusion matrices to ``<out_dir>/<job>.png``.  A record probed already with the same
    ``settings`` is read back, not probed again (a grid probed across sittings, or on a fresh
    clone, resumes); one probed with other settings is an error naming both."""
    settings = {k: settings[k] for k in PROBE_SETTINGS}
    todo, records = records_with_weights(record_dir, "probe")
    if len(todo) < len(records):
        log(f"records without weights, not probed: {', '.join(r['job'] for r in records if not r.get('weights'))}")
    os.makedirs(out_dir, exist_ok=True)
    files = []
    for rec in todo:
        path = probe_file_path(out_dir, rec["job"])
        if os.path.isfile(path):
            done = read_probe_file(path)
            if done.get("settings") != settings:
                raise ValueError(
                    f"{path} was probed with {done.get('settings')}, this run asks {settings}: remove the file "
                    "to probe it again, or give another out_dir="
                )
            log(f"{rec['job']}: probed already ({path})")
            files.append(done)
            continue
        weights = os.path.join(record_dir, str(rec["weights"]))
        t0 = time.perf_counter()
        data = collect(
            weights,
            settings["split"],
            int(settings["num_episodes"]),
            int(settings["num_envs"]),
            int(settings["seed"]),
            device,
            progress=progress,
            precision=settings["precision"],
        )
        res = probe(data, float(settings["train_fraction"]), int(settings["seed"]))
        payload = {
            "format": PROBE_FORMAT,
            "job": rec["job"],
            "factors": rec.get("factors") or {},
            "weights": weights,
            "settings": settings,
            "commit": git_commit(),
            "machine": machine_info(),
            "wall_s": round(time.perf_counter() - t0, 1),
            "probes": plain_results(res),
        }
        plot_confusions({rec["job"]: res}, os.path.join(out_dir, f"{rec['job']}.png"))
        with atomic_path(path, "probe file") as tmp, open(tmp, "w", encoding="utf-8") as f:
            json.dump(payload, f, indent=1)
        accs = ", ".join(
            f"{n} {100 * r['accuracy']:.1f} % (majority {100 * r['baseline']:.1f})" for n, r in res.items()
        )
        log(f"{rec['job']}: {accs} -> {path}")
        files.append(payload)
    return files, records


def probe_runs(files: Sequence[Dict[str, Any]], records: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The probe files as runs for the table code (``records_as_runs``'s shape: the records' tags
    and factors), their metrics the ``PROBE_COLUMNS`` (fractions)."""
    by_job = {r["run_name"]: r for r in records_as_runs(records)}
    runs = []
    for f in files:
        metrics = {}
        for name, r in f["probes"].items():
            metrics[f"{name} acc"], metrics[f"{name} majority"] = r["accuracy"], r["baseline"]
            metrics[f"{name} above majority"] = r["accuracy"] - r["baseline"]
        runs.append(dict(by_job[f["job"]], metrics=metrics))
    return runs


def probe_table_markdown(runs: Sequence[Dict[str, Any]], contrast: Optional[str] = "loss/aux") -> str:
    """The probes of a grid as markdown: per row held-out accuracy, the majority baseline and the
    accuracy above it (mean ± std over seeds, %) and, where ``contrast`` is a factor, its effect on
    each probe's accuracy and accuracy above the majority (Welch's t-interval over seeds,
    percentage points)."""
    out = [to_markdown(sweep_table(runs, PROBE_COLUMNS, sweep="probes"))]
    if contrast and contrast in factor_keys(runs):
        effects = [f"{name} {kind}" for kind in ("acc", "above majority") for name in PROBES]
        out.append(contrasts_markdown(contrasts(runs, contrast, metrics=effects, sweep="probes")))
    return "\n\n".join(out)


def probe_grid(
    record_dir: str, out_dir: str, settings: Dict[str, Any], device: str = "cpu", progress: bool = True
) -> Tuple[str, str]:
    """``probe_records``, then the grid's probe table (``probe_table_markdown``) written to
    ``<out_dir>/table.md`` under a line that says what was probed how: ``(table, its path)``."""
    files, records = probe_records(record_dir, out_dir, settings, device, progress=progress)
    table = probe_table_markdown(probe_runs(files, records))
    head = (
        f"Linear probes on the GRU state of the records in {record_dir}: held-out accuracy and the majority "
        f"class, %, mean ± std over seeds ({settings['num_episodes']} {settings['split']} episodes per record, "
        f"{100 * float(settings['train_fraction']):g} % of them to fit, seed {settings['seed']}, precision "
        f"{settings['precision']}; `multion probe records={record_dir}`)."
    )
    path = os.path.join(out_dir, "table.md")
    with atomic_path(path, "probe table") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(head + "\n\n" + table + "\n")
    return table, path
