"""Sweeps: a two-job grid on a temporary mlflow store (parent run + tagged children), a grid that
survives a failed job, a sweep over an option that does not exist failing before any job, jobs
refused by the config check, and the protocols of the named grids."""

from __future__ import annotations

import json
import subprocess
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.cli.test_cli import TINY
from tests.run_multion import run_multion

TINY_SWEEP = [o for o in TINY if not o.startswith("eval_episodes")] + [
    "eval_episodes=2",
    "compare_random=false",
    "total_steps=16",
]


def run_sweep(args, cwd: Path) -> subprocess.CompletedProcess:
    return run_multion(["train", "-m", *args], cwd)


def finished_sweep(store: Path, name: str, jobs: int):
    """The store's one sweep (``parent``, ``children``), checked: a FINISHED parent run named
    ``name`` that counted ``jobs`` jobs and no failure, and ``jobs`` children of it, of its sweep_id."""
    from multion.train.tracking import read_runs

    runs = read_runs(str(store), "multion")
    parents = [r for r in runs if r["tags"].get("multion.role") == "sweep"]
    children = [r for r in runs if r["tags"].get("mlflow.parentRunId")]
    assert len(parents) == 1 and len(children) == jobs
    parent = parents[0]
    assert parent["tags"]["sweep"] == name and parent["status"] == "FINISHED"
    assert parent["metrics"]["sweep/jobs"] == jobs and parent["metrics"]["sweep/failed"] == 0
    assert {c["tags"]["mlflow.parentRunId"] for c in children} == {parent["run_id"]}
    assert {c["tags"]["sweep_id"] for c in children} == {parent["tags"]["sweep_id"]}
    return parent, children


@contextmanager
def packaged_configs():
    """Compose the package's configs (plugins registered) inside this block."""
    from hydra import initialize_config_module

    from multion.cli.main import load_plugins

    load_plugins()
    with initialize_config_module("multion.configs", version_base=None):
        yield


def grid_of(name):
    """``ablation=name``'s composed config (with ``hydra``) and each job's overrides, in the
    sweeper's order (inside ``packaged_configs``)."""
    from hydra import compose
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    c = compose("train", overrides=[f"ablation={name}"], return_hydra_config=True)
    params = [f"{k}={v}" for k, v in c.hydra.sweeper.params.items()]
    return c, BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(params), None)[0]


def jobs_of(name):
    """Each job's composed config of ``ablation=name`` (inside ``packaged_configs``)."""
    from hydra import compose

    return [compose("train", overrides=[f"ablation={name}", *j]) for j in grid_of(name)[1]]


@pytest.mark.slow  # two tiny jobs under mlflow: about 1 minute
def test_two_job_sweep_parent_and_children(tmp_path):
    from multion.train.tracking import read_runs

    store = tmp_path / "mlruns"
    args = [
        *TINY_SWEEP,
        f"tracking.uri={store}",
        "loss/aux=[],[observed]",
        "sweep_name=mini",
        f"hydra.sweep.dir={tmp_path / 'sweep'}",
    ]
    p = run_sweep(args, tmp_path)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "2 of 2 jobs finished" in p.stdout
    parent, children = finished_sweep(store, "mini", 2)
    assert sorted(c["tags"]["factor.loss/aux"] for c in children) == ["[]", "[observed]"]
    assert sorted(c["tags"]["aux_losses"] for c in children) == ["none", "observed"]
    assert all("eval/success" in c["metrics"] for c in children)
    # each job has its own checkpoint folder
    assert (tmp_path / "sweep" / "0" / "checkpoints" / "latest.pt").is_file()
    assert (tmp_path / "sweep" / "1" / "checkpoints" / "latest.pt").is_file()

    # the paper-style table of the sweep, printed, written and logged to the parent run
    p = run_multion(["table", "mini", f"tracking.uri={store}", f"out_dir={tmp_path / 'tab'}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("| [")]
    assert len(lines) == 2 and lines[0].startswith("| [] |") and lines[1].startswith("| [observed] |")
    assert all(ln.endswith("| 1 |") for ln in lines)
    assert (tmp_path / "tab" / "table.tex").is_file() and (tmp_path / "tab" / "table.csv").is_file()
    from mlflow.tracking import MlflowClient

    from multion.train.tracking import resolve_tracking_uri

    client = MlflowClient(tracking_uri=resolve_tracking_uri(str(store))[0])
    logged = {a.path for a in client.list_artifacts(parent["run_id"], "table")}
    assert logged == {"table/table.md", "table/table.tex", "table/table.csv"}
    p = run_multion(["table", "nosuch", f"tracking.uri={store}"], tmp_path)
    assert p.returncode != 0 and "no sweep 'nosuch'" in p.stderr and "mini (" in p.stderr

    # its learning curves, one per factor combination, written and logged
    png = tmp_path / "curves.png"
    p = run_multion(
        [
            "plot",
            "mini",
            f"tracking.uri={store}",
            "metric=loss/value_loss",
            f"out={png}",
        ],
        tmp_path,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 curves, 2 runs" in p.stdout and png.read_bytes()[:4] == b"\x89PNG"
    assert {a.path for a in client.list_artifacts(parent["run_id"], "plots")} == {"plots/curves.png"}

    # the same sweep again is a new sweep id, never mixed with the first
    p = run_sweep(args[:-1] + [f"hydra.sweep.dir={tmp_path / 'sweep2'}"], tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    runs = read_runs(str(store), "multion")
    ids = {r["tags"]["sweep_id"] for r in runs if r["tags"].get("multion.role") == "sweep"}
    assert len(ids) == 2


@pytest.mark.slow  # a grid of three tiny jobs: about 30 s
def test_failed_job_does_not_stop_the_grid(tmp_path):
    # in parallel worker processes (Hydra's joblib launcher): the failure is reported across processes
    args = [
        *TINY_SWEEP,
        "tracking=none",
        "agent.hidden_size=-1,16",
        f"hydra.sweep.dir={tmp_path / 's'}",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
    ]
    p = run_sweep(args, tmp_path)
    assert p.returncode != 0
    assert "1 of 2 jobs finished" in p.stdout
    assert "FAILED job 0 [" in p.stdout and "hidden_size must be >= 1" in p.stdout
    assert (tmp_path / "s" / "1" / "checkpoints" / "latest.pt").is_file()  # the other job ran to the end


def test_unknown_option_fails_before_any_job(tmp_path):
    args = [*TINY_SWEEP, "tracking=none", "loss/aux=[observed],[directoin]", f"hydra.sweep.dir={tmp_path / 's'}"]
    p = run_sweep(args, tmp_path)
    assert p.returncode != 0
    err = p.stdout + p.stderr
    assert "directoin" in err and "direction" in err  # names the bad value and the valid options
    assert not (tmp_path / "s" / "0" / "checkpoints").exists()


def test_the_small_reproduction_grids_fix_their_protocol():
    """table1_small / table2_small (docs/results.md): 2-ON, 300k steps, 200 test episodes with
    argmax, exact separate clipping, seeds 0-2 varying slowest; learn_1on: the learning preset."""
    from hydra import compose

    grids = {"table1_small": (18, 6), "table2_small": (12, 2), "learn_1on": (2, 1)}
    with packaged_configs():
        for name, (n, n_aux) in grids.items():
            c, jobs = grid_of(name)
            assert len(jobs) == n and c.sweep_name == name and c.threads == 1, name
            factors = [dict(o.split("=", 1) for o in j) for j in jobs]
            seeds = [int(f["seed"]) for f in factors]
            assert seeds == sorted(seeds) and set(seeds) == ({0, 1} if n == 2 else {0, 1, 2})  # slowest
            assert len({f.get("loss/aux") for f in factors}) == n_aux, name
            cfgs = [compose("train", overrides=[f"ablation={name}", *j]) for j in (jobs[0], jobs[-1])]
            assert all(j.eval_episodes == 200 and j.eval_deterministic for j in cfgs)
            if name == "learn_1on":
                assert {(j.dataset.num_goals, j.total_steps, j.eval_split) for j in cfgs} == {(1, 640_000, "val")}
            else:
                assert {
                    (j.dataset.num_goals, j.total_steps, j.eval_split, j.loss.aux_clip_every, j.agent.map_size)
                    for j in cfgs
                    if j.agent.name == "proj_neural_map"
                } == {(2, 300_000, "test", 1, 32)}


def test_the_learning_grids_fix_their_protocol():
    """learn_1on_agents: ProjNeuralMap small (first, slowest factor) and NoMap on learn_1on, whose
    NoMap jobs are learn_1on's own; learn_3on: NoMap + aux on 3-ON at its preset's 300k, val; recipe_1on_c:
    the reference's recipe against train.yaml's (docs/results.md)."""
    from hydra import compose

    with packaged_configs():
        agents = jobs_of("learn_1on_agents")
        assert [(j.agent.name, j.agent.get("map_size"), j.seed) for j in agents] == [
            ("proj_neural_map", 32, 0),
            ("proj_neural_map", 32, 1),
            ("no_map", None, 0),
            ("no_map", None, 1),
        ]
        for j in agents:
            assert sorted(j.loss.aux) == ["direction", "distance", "observed"] and j.threads == 1
            assert (j.dataset.num_goals, j.total_steps, j.eval_split, j.eval_episodes) == (1, 640_000, "val", 200)
        for mine, theirs in zip(agents[2:], jobs_of("learn_1on")):  # the same NoMap jobs as learn_1on's
            mine.sweep_name = theirs.sweep_name
            assert mine == theirs

        three = jobs_of("learn_3on")  # the preset's own budget
        assert [(j.dataset.num_goals, j.task.max_steps, j.seed) for j in three] == [(3, 400, 0), (3, 400, 1)]
        for j in three:
            assert j.agent.name == "no_map" and sorted(j.loss.aux) == ["direction", "distance", "observed"]
            assert (j.total_steps, j.eval_split, j.eval_episodes, j.eval_deterministic) == (300_000, "val", 200, True)

        recipe = jobs_of("recipe_1on_c")  # the reference's recipe against train.yaml's, seed slowest
        assert [(j.seed, j.ppo.linear_decay, j.ppo.max_grad_norm, j.loss.aux_grad_mode) for j in recipe] == [
            (0, True, 0.2, "joint"),
            (0, False, 0.5, "separate"),
            (1, True, 0.2, "joint"),
            (1, False, 0.5, "separate"),
        ]
        for j in recipe:
            assert (j.dataset.num_goals, j.total_steps, j.eval_split, j.eval_episodes) == (1, 300_000, "val", 200)
            assert j.ppo.decay_steps is None and sorted(j.loss.aux) == ["direction", "distance", "observed"]
        plain = compose(
            "train",
            overrides=[
                "preset=learn_1on",
                "total_steps=300000",
                "seed=1",
                "threads=1",
                "renderer.num_threads=1",
                "compare_random=false",
            ],
        )
        recipe[3].sweep_name = plain.sweep_name
        assert recipe[3] == plain  # recipe_change=none is train.yaml's recipe itself

        batch = jobs_of("learn_1on_batch")  # the recurrent batch shape: 4 x 4 against 2 x 8 sequences
        assert [(j.ppo.num_minibatches, j.ppo.epochs, j.seed) for j in batch] == [
            (4, 2, 0),
            (4, 2, 1),
            (2, 2, 0),
            (2, 2, 1),
        ]
        for j in batch:
            assert (j.agent.name, j.dataset.num_goals, j.total_steps, j.eval_split, j.eval_episodes) == (
                "no_map",
                1,
                640_000,
                "val",
                200,
            )
            assert (j.precision, j.gru_impl, j.threads) == ("auto", "auto", 1)
        fp32 = jobs_of("learn_1on_fp32")  # its fp32 arm: the same jobs as learn_1on_batch's first two
        assert [(j.precision, j.seed) for j in fp32] == [("fp32", 0), ("fp32", 1)]
        for mine, theirs in zip(fp32, batch[:2]):
            mine.sweep_name, mine.precision = theirs.sweep_name, theirs.precision
            assert mine == theirs

        base = jobs_of("learn_2on_base")  # 2-ON from scratch at 1.5M, records in docs/results
        assert [j.seed for j in base] == [0, 1]
        for j in base:
            assert (j.agent.name, j.dataset.num_goals, j.task.max_steps, j.total_steps) == ("no_map", 2, 300, 1_500_000)
            assert (j.eval_split, j.eval_episodes, j.record_dir, j.record_weights) == (
                "val",
                200,
                "docs/results/learn_2on_base",
                True,
            )
            assert sorted(j.loss.aux) == ["direction", "distance", "observed"] and j.task.wrong_found_penalty == 0
        longer = jobs_of("learn_2on_2m")  # the same jobs at 2M env steps
        for mine, theirs in zip(longer, base):
            assert mine.total_steps == 2_000_000
            mine.total_steps, mine.sweep_name, mine.record_dir = (
                theirs.total_steps,
                theirs.sweep_name,
                theirs.record_dir,
            )
            assert mine == theirs
        cost = jobs_of("learn_2on_goalcost")  # one change: a cost for a wrong FOUND at another goal
        for mine, theirs in zip(cost, base):
            assert (mine.task.wrong_found_penalty, mine.task.wrong_found_at_goal_only) == (1.0, True)
            mine.task.wrong_found_penalty, mine.task.wrong_found_at_goal_only = 0.0, False
            mine.sweep_name, mine.record_dir = theirs.sweep_name, theirs.record_dir
            assert mine == theirs


def test_table2_on_the_3on_chain_fixes_its_protocol():
    """Table 2 small (docs/results.md): the 3-ON chain cut at its stage boundary into two grids of
    the same 12 jobs (ProjNeuralMap + aux first, seed slowest); the first stage's NoMap + aux jobs
    of seeds 0 and 1 are learn_2on_base's (their records were copied); the second starts each job
    from its own record and evaluates on 200 test episodes."""
    arms = [(a, aux, s) for s in (0, 1, 2) for a in ("proj_neural_map", "no_map") for aux in (True, False)]
    from hydra import compose

    with packaged_configs():
        first, second = jobs_of("table2_2on"), jobs_of("table2_3on")
        for jobs in (first, second):
            assert [(j.agent.name, bool(j.loss.aux), j.seed) for j in jobs] == arms
            for j in jobs:
                assert j.threads == 1 and j.record_weights and j.eval_episodes == 200 and j.eval_deterministic
                assert sorted(j.loss.aux) in ([], ["direction", "distance", "observed"])
                assert j.agent.get("map_size") in (None, 32)
        for j in first:  # the chain's first stage: preset=learn_3on's stages[0]
            assert (j.dataset.num_goals, j.task.max_steps, j.total_steps, j.eval_split, j.init_from) == (
                2,
                300,
                1_500_000,
                "val",
                None,
            )
            assert j.record_dir == "docs/results/table2_2on" and not j.stages
        for j in second:  # its second stage, from each job's own first-stage record
            assert (j.dataset.num_goals, j.task.max_steps, j.total_steps, j.eval_split) == (3, 400, 1_000_000, "test")
            assert j.init_from == "record:docs/results/table2_2on" and not j.stages
            assert j.record_dir == "docs/results/table2_3on" and j.dataset.seed == 0
        chain = compose("train", overrides=["preset=learn_3on"]).stages
        assert [(s.total_steps, s.get("dataset", {}).get("num_goals")) for s in chain] == [
            (1_500_000, 2),
            (1_000_000, None),
        ]
        for mine, theirs in zip(
            [j for j in first if j.agent.name == "no_map" and j.loss.aux][:2], jobs_of("learn_2on_base")
        ):
            mine.sweep_name, mine.record_dir = theirs.sweep_name, theirs.record_dir
            assert mine == theirs


def test_table1_on_the_3on_chain_shares_table2s_jobs():
    """Table 1 small's follow-up grids (ProjNeuralMap x six loss sets x seeds 0-1, the two stages of
    the 3-ON chain): named by the same factors as Table 2's, so that its jobs without and with all
    three losses are Table 2's, config for config (their records are copied, not rerun); every other
    job differs from them only in its loss set."""
    from multion.experiments.sweep import _swept_keys

    three = ["direction", "distance", "observed"]
    six = [[], ["observed"], ["direction"], ["distance"], ["direction", "distance"], three]
    with packaged_configs():
        for mine_name, theirs_name in (("table1_2on", "table2_2on"), ("table1_3on", "table2_3on")):
            factors = _swept_keys(grid_of(mine_name)[0])
            assert factors == _swept_keys(grid_of(theirs_name)[0]) == ["seed", "agent", "loss/aux"]
            mine, theirs = jobs_of(mine_name), jobs_of(theirs_name)
            assert [(list(j.loss.aux), j.seed) for j in mine] == [(a, s) for s in (0, 1) for a in six]
            assert all(j.record_dir == f"docs/results/{mine_name}" and j.agent.map_size == 32 for j in mine)
            shared = {(tuple(j.loss.aux), j.seed): j for j in theirs if j.agent.name == "proj_neural_map"}
            for j in mine:
                other = shared.get((tuple(j.loss.aux), j.seed)) or shared[((), j.seed)]
                j.sweep_name, j.record_dir, j.loss.aux = other.sweep_name, other.record_dir, other.loss.aux
                if mine_name == "table1_3on":
                    assert j.init_from == "record:docs/results/table1_2on"
                    j.init_from = other.init_from
                assert j == other


def test_the_oracle_grids_are_table2s_jobs_with_the_agent_changed():
    """The oracle follow-up (OracleMap, OracleEgoMap x {none, all three} x seeds 0-1 on the 3-ON
    chain): each job is Table 2 small's NoMap job of the same loss set and seed but for its agent,
    its grid's name and folders: the same task, budget, recipe, oracle crop and labels."""
    with packaged_configs():
        for mine_name, theirs_name in (("oracle_2on", "table2_2on"), ("oracle_3on", "table2_3on")):
            mine, theirs = jobs_of(mine_name), jobs_of(theirs_name)
            assert [(j.agent.name, bool(j.loss.aux), j.seed) for j in mine] == [
                (a, aux, s) for s in (0, 1) for a in ("oracle_map", "oracle_ego_map") for aux in (True, False)
            ]
            no_map = {(bool(j.loss.aux), j.seed): j for j in theirs if j.agent.name == "no_map"}
            for j in mine:
                other = no_map[(bool(j.loss.aux), j.seed)]
                assert j.record_dir == f"docs/results/{mine_name}" and j.oracle.crop_size == 50
                if mine_name == "oracle_3on":
                    assert j.init_from == "record:docs/results/oracle_2on"
                    j.init_from = other.init_from
                j.sweep_name, j.record_dir, j.agent = other.sweep_name, other.record_dir, other.agent
                assert j == other


def test_the_map_agent_selection_is_table2s_map_jobs_with_the_agent_changed():
    """Issue 43's selection, stage A (docs/results.md, "Follow-up: choosing the map agent"): the two
    ProjNeuralMap-small variants x seeds 1, 2 with the three losses, each job Table 2 small's first-
    stage ProjNeuralMap-small + aux job of the same seed but for its agent, its grid's folders and
    the precision pinned to fp32 (table2_2on's records of those seeds trained in fp32)."""
    FIT = [[32, 4, 2], [64, 3, 2], [32, 2, 1]]  # f_m's strides for the 25-cell crop
    with packaged_configs():
        mine, theirs = jobs_of("select_pnm_2on"), jobs_of("table2_2on")
        assert [(j.agent.name, j.agent.map_encoder_spec, j.agent.projection_layer, j.seed) for j in mine] == [
            ("proj_neural_map", spec, layer, s) for s in (1, 2) for spec, layer in ((FIT, None), (FIT, 1))
        ]
        small = {j.seed: j for j in theirs if j.agent.name == "proj_neural_map" and j.loss.aux}
        for j in mine:
            other = small[j.seed]
            assert j.record_dir == "docs/results/select_pnm_2on" and j.precision == "fp32"
            assert other.precision == "auto"
            j.sweep_name, j.record_dir, j.agent, j.precision = (
                other.sweep_name,
                other.record_dir,
                other.agent,
                other.precision,
            )
            assert j == other


def test_the_map_agent_selection_stage_b_is_stage_as_choice_at_two_other_learning_rates():
    """Stage B (committed after stage A's records): ProjNeuralMap-fine, stage A's choice, at ppo.lr
    1.25e-4 and 5e-4 x seeds 1, 2, each job stage A's ProjNeuralMap-fine job of its seed but for its
    learning rate and its grid's folders."""
    with packaged_configs():
        mine, theirs = jobs_of("select_pnm_lr_2on"), jobs_of("select_pnm_2on")
        assert [(j.agent.projection_layer, j.ppo.lr, j.seed) for j in mine] == [
            (1, lr, s) for s in (1, 2) for lr in (1.25e-4, 5e-4)
        ]
        fine = {j.seed: j for j in theirs if j.agent.projection_layer == 1}
        for j in mine:
            other = fine[j.seed]
            assert j.record_dir == "docs/results/select_pnm_lr_2on" and j.precision == "fp32"
            assert other.ppo.lr == 2.5e-4
            j.sweep_name, j.record_dir, j.ppo.lr = other.sweep_name, other.record_dir, other.ppo.lr
            assert j == other


def test_the_small_oracle_rows_are_table2s_no_map_aux_jobs_with_the_agent_and_seed_changed():
    """Issue 43's oracle rows (docs/results.md, "Follow-up: the oracle rows at CPU scale"): OracleMap
    and OracleEgoMap reading the centred 25 cells of the task's 50-cell crop, with the three losses,
    seeds 3, 4: each job is Table 2 small's first-stage NoMap + aux job but for its agent, its seed,
    its grid's folders and the precision pinned to fp32; the task's crop (and so every label) is
    the reference's."""
    with packaged_configs():
        mine = jobs_of("oracle_small_2on")
        assert [(j.agent.name, j.agent.input_crop, j.seed) for j in mine] == [
            (a, 25, s) for s in (3, 4) for a in ("oracle_map", "oracle_ego_map")
        ]
        no_map_aux = next(j for j in jobs_of("table2_2on") if j.agent.name == "no_map" and j.loss.aux)
        for j in mine:
            assert j.record_dir == "docs/results/oracle_small_2on" and j.precision == "fp32"
            assert not j.record_weights and no_map_aux.record_weights  # nothing chains from these rows
            assert j.oracle.crop_size == 50 and sorted(j.loss.aux) == ["direction", "distance", "observed"]
            other = no_map_aux.copy()
            other.sweep_name, other.record_dir, other.agent = j.sweep_name, j.record_dir, j.agent
            other.seed, other.precision, other.record_weights = j.seed, j.precision, j.record_weights
            assert j == other


def test_table2s_second_edition_is_table2s_grid_with_the_map_agent_its_lr_and_the_seeds_changed():
    """Issue 43's Table 2 small, second edition (docs/results.md): each job of both stages is
    Table 2 small's job of the same agent (ProjNeuralMap-small for the map arm), loss set and stage
    but for the map agent (ProjNeuralMap-fine at stage B's learning rate; NoMap keeps the main
    job's), the fresh seeds, the precision pinned to fp32 and the folders. The seed varies slowest,
    the arm next (two jobs side by side are one agent's two loss sets); records are named as
    table2_2on's are, and the second stage starts from the first's record of the same name."""
    from hydra import compose

    from multion.experiments.sweep import _swept_keys
    from multion.train.tracking import job_run_name

    aux = ["direction", "distance", "observed"]
    with packaged_configs():
        fine = next(j for j in jobs_of("select_pnm_2on") if j.agent.get("projection_layer") == 1)
        for stage, first in (("table2b_2on", "table2_2on"), ("table2b_3on", "table2_3on")):
            mine = jobs_of(stage)
            seed0 = [job for job in grid_of(first)[1] if "seed=0" in job]  # the seed is no config's
            theirs = [compose("train", overrides=[f"ablation={first}", *job]) for job in seed0]
            arms = [(j.agent.name, j.agent.get("projection_layer"), j.ppo.lr, sorted(j.loss.aux), j.seed) for j in mine]
            assert arms == [
                (agent, layer, lr, a, s)
                for s in (3, 4, 5)
                for agent, layer, lr in (("proj_neural_map", 1, 5e-4), ("no_map", None, 2.5e-4))
                for a in (aux, [])
            ]
            c, grid = grid_of(stage)
            factors = _swept_keys(c)
            assert factors == ["seed", "arm", "loss/aux"]
            swept = [{k: v for k, v in (o.split("=", 1) for o in job) if k.lstrip("+") in factors} for job in grid]
            names = [job_run_name(job) for job in swept]
            assert names[:2] == ["proj_neural_map_fine-direction+distance+observed-s3", "proj_neural_map_fine-noaux-s3"]
            assert names[2:4] == ["no_map-direction+distance+observed-s3", "no_map-noaux-s3"]
            base = {(j.agent.name, bool(j.loss.aux)): j for j in theirs}
            assert len(base) == 4
            for j in mine:
                assert j.record_dir == f"docs/results/{stage}" and j.precision == "fp32"
                assert j.init_from == (None if stage == "table2b_2on" else "record:docs/results/table2b_2on")
                key = (j.agent.name, bool(j.loss.aux))  # table2_2on's map agent is ProjNeuralMap-small
                other = base[key].copy()
                if j.agent.name == "proj_neural_map":  # the map agent: ProjNeuralMap-fine's own config
                    assert j.agent == fine.agent
                    other.agent, other.ppo.lr = j.agent, j.ppo.lr
                other.sweep_name, other.record_dir, other.init_from = j.sweep_name, j.record_dir, j.init_from
                other.seed, other.precision, other.record_weights = j.seed, j.precision, j.record_weights
                assert j == other, (stage, key)


def test_the_gate_selection_is_table2bs_map_aux_jobs_with_the_arm_seed_and_split_changed():
    """Issue 43's gate selection (docs/results.md, "Follow-up: a map agent that reads its target"):
    ProjNeuralMap-fine and the same agent with the target gate, both at 5e-4 with the three losses,
    seeds 1, 2 varying slowest (the two jobs side by side are one seed's two arms). Each job of both
    stages is the second edition's ProjNeuralMap-fine + aux job of its stage but for the gate, the
    seed and the folders; the second stage starts from the first's records and plays VAL episodes,
    where the table's plays test."""
    aux = ["direction", "distance", "observed"]
    with packaged_configs():
        stages = (("select_gate_2on", "table2b_2on", "val"), ("select_gate_3on", "table2b_3on", "test"))
        for stage, table, split in stages:
            mine = jobs_of(stage)
            assert [(j.agent.name, j.agent.target_gate, j.ppo.lr, sorted(j.loss.aux), j.seed) for j in mine] == [
                ("proj_neural_map", gate, 5e-4, aux, s) for s in (1, 2) for gate in (False, True)
            ]
            fine_aux = next(
                j for j in jobs_of(table) if j.agent.name == "proj_neural_map" and j.loss.aux and j.seed == 3
            )
            assert fine_aux.eval_split == split and not fine_aux.agent.target_gate
            for j in mine:
                assert j.record_dir == f"docs/results/{stage}" and j.precision == "fp32" and j.eval_split == "val"
                assert j.init_from == (None if stage == "select_gate_2on" else "record:docs/results/select_gate_2on")
                other = fine_aux.copy()
                other.agent.target_gate = j.agent.target_gate
                other.sweep_name, other.record_dir, other.init_from = j.sweep_name, j.record_dir, j.init_from
                other.seed, other.eval_split = j.seed, j.eval_split
                assert j == other, (stage, j.seed, j.agent.target_gate)


LARGE_HOUSES = {"min_rooms": 4, "max_rooms": 7, "min_area": 40.0, "max_area": 150.0}


def test_the_large_house_presets_are_the_small_ones_with_only_the_houses_changed():
    """preset=learn_2on_large / learn_3on_large (issue 43's larger houses): learn_2on's / learn_3on's
    composed config, train and eval, but for the houses (4-7 rooms of 40-150 m^2), the legs (up to
    12 m) and the step limits (600 for 2-ON, 800 for 3-ON; the 3-ON chain's first stage 600)."""
    from hydra import compose

    with packaged_configs():
        for small, limit in (("learn_2on", 600), ("learn_3on", 800)):
            for command in ("train", "eval"):
                large = compose(command, overrides=[f"preset={small}_large"])
                other = compose(command, overrides=[f"preset={small}"])
                assert {k: large.scene[k] for k in LARGE_HOUSES} == LARGE_HOUSES
                assert large.dataset.max_distance == 12.0 and large.task.max_steps == limit
                for k in LARGE_HOUSES:
                    other.scene[k] = large.scene[k]
                other.dataset.max_distance, other.task.max_steps = 12.0, limit
                if command == "train" and small == "learn_3on":
                    assert [s.task.max_steps for s in large.stages if "task" in s] == [600]
                    other.stages = large.stages
                    assert [s.total_steps for s in large.stages] == [1500000, 1000000]
                assert large == other, (small, command)


def test_the_large_house_pilot_is_table2bs_aux_jobs_in_the_larger_houses():
    """Issue 43's pilot in larger houses (docs/results.md, "A pilot in larger houses"): NoMap and
    ProjNeuralMap-fine (its map 40 cells), both with the three losses, seed 1, 1M env steps; each
    job is the second edition's first-stage job of the same arm and loss set but for the houses
    (preset=learn_2on_large), the map's size, the seed, the budget and the folders."""
    aux = ["direction", "distance", "observed"]
    with packaged_configs():
        mine = jobs_of("pilot_large_2on")
        arms = [(j.agent.name, j.agent.get("map_size"), j.ppo.lr, sorted(j.loss.aux), j.seed) for j in mine]
        assert arms == [("proj_neural_map", 40, 5e-4, aux, 1), ("no_map", None, 2.5e-4, aux, 1)]
        base = {j.agent.name: j for j in jobs_of("table2b_2on") if j.loss.aux and j.seed == 3}
        for j in mine:
            assert j.record_dir == "docs/results/pilot_large_2on" and j.precision == "fp32" and j.eval_split == "val"
            assert j.total_steps == 1000000 and j.init_from is None and j.record_weights
            other = base[j.agent.name].copy()
            other.scene, other.dataset, other.task = j.scene, j.dataset, j.task
            if j.agent.name == "proj_neural_map":
                assert j.agent.map_size == 40 and other.agent.map_size == 32
                other.agent.map_size = 40
            other.sweep_name, other.record_dir, other.seed, other.total_steps = (
                j.sweep_name,
                j.record_dir,
                j.seed,
                j.total_steps,
            )
            assert j == other, j.agent.name
            assert {k: j.scene[k] for k in LARGE_HOUSES} == LARGE_HOUSES and j.task.max_steps == 600


def test_the_curriculum_pilot_is_table2bs_first_stage_continued_in_the_larger_houses():
    """Issue 43's second pilot in larger houses: each job is the second edition's first-stage job of
    the same arm, loss set and seed, continued from that job's record (its name is the same) in
    preset=learn_2on_large's houses for 500k env steps, but for the folders."""
    from multion.experiments.sweep import _swept_keys

    with packaged_configs():
        mine = jobs_of("pilot_large_2on_from_small")
        base = {(j.agent.name, bool(j.loss.aux), j.seed): j for j in jobs_of("table2b_2on")}
        assert len(mine) == 8 and _swept_keys(grid_of("pilot_large_2on_from_small")[0]) == ["seed", "arm", "loss/aux"]
        for j in mine:
            assert j.init_from == "record:docs/results/table2b_2on" and j.total_steps == 500000
            assert {k: j.scene[k] for k in LARGE_HOUSES} == LARGE_HOUSES and j.task.max_steps == 600
            other = base[(j.agent.name, bool(j.loss.aux), j.seed)].copy()
            assert other.init_from is None
            other.scene, other.dataset, other.task = j.scene, j.dataset, j.task
            other.sweep_name, other.record_dir, other.init_from = j.sweep_name, j.record_dir, j.init_from
            other.total_steps = j.total_steps
            assert j == other, (j.agent.name, j.seed)


def test_named_ablations_expand_to_the_papers_grids():
    from hydra import compose

    sizes = {"aux_losses": 18, "aux_losses_paper": 18, "agents": 24, "agents_paper": 24}
    with packaged_configs():
        for name, n in sizes.items():
            c, jobs = grid_of(name)
            assert len(jobs) == n, name
            assert c.sweep_name == name and c.compare_random is False
            for job in (jobs[0], jobs[-1]):  # every job's overrides compose
                job_cfg = compose("train", overrides=[f"ablation={name}", *job])
                assert job_cfg.seed in (1, 2, 3)
            aux_sets = {
                tuple(sorted(dict(compose("train", overrides=[f"ablation={name}", *j]).loss.aux))) for j in jobs[::3]
            }
            want = 6 if name.startswith("aux") else 2
            assert len(aux_sets) == want, (name, aux_sets)


def test_the_factors_are_the_grids_keys_each_once():
    """A key the ablation sweeps stays a factor when the command line replaces its values or fixes
    one (``seed=1``: a part of the grid; the job's names do not change), and is named once; the
    jobs are the sweeper's (the command line's values win)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    from multion.experiments.sweep import _grid, _swept_keys

    params = {"agent": "no_map,proj_neural_map", "loss/aux": "[],[observed]", "seed": "1,2,3"}
    task = ["agent=no_map,oracle_map", "seed=1", "+recipe_change=none,reference"]
    cfg = OmegaConf.create(
        {"hydra": {"overrides": {"task": task}, "sweeper": {"_target_": "x.BasicSweeper", "params": params}}}
    )
    assert _swept_keys(cfg) == ["agent", "loss/aux", "seed", "recipe_change"]
    jobs = _grid(cfg)
    assert len(jobs) == 2 * 2 * 2
    assert {tuple(o.split("=")[0] for o in j) for j in jobs} == {("agent", "loss/aux", "seed", "+recipe_change")}
    assert {j[0] for j in jobs} == {"agent=no_map", "agent=oracle_map"} and {j[2] for j in jobs} == {"seed=1"}
    args = [f"{k}={v}" for k, v in params.items()] + task
    assert jobs == BasicSweeper.split_arguments(OverridesParser.create().parse_overrides(args), None)[0]


def test_a_config_group_added_with_plus_is_an_option_not_a_key():
    """+recipe_change=reference selects configs/recipe_change/reference.yaml (ablation=recipe_1on_c
    sweeps it); a '+' key on a fixed node is still refused."""
    from hydra import compose

    from multion.cli.schema import ConfigError, validate

    with packaged_configs():
        cfg = compose("train", overrides=["+recipe_change=reference"])
        validate("train", cfg, ["+recipe_change=reference"])
        assert (cfg.ppo.linear_decay, cfg.ppo.max_grad_norm, cfg.loss.aux_grad_mode) == (True, 0.2, "joint")
        assert compose("train", overrides=["+recipe_change=none"]) == compose("train")
        cfg = compose("train", overrides=["+ppo.lrr=1e-4"])
        with pytest.raises(ConfigError, match=r"ppo has no key 'lrr'.*did you mean 'ppo.lr'"):
            validate("train", cfg, ["+ppo.lrr=1e-4"])


def test_a_job_refused_by_the_config_check_is_recorded_with_its_reason(tmp_path):
    """Each job of this grid fails validation (seed=-5): the sweep's end names the reason for each,
    where it said 'its process ended without one'; the '+group' factor is named without its '+'."""
    args = [
        *TINY_SWEEP,
        "tracking=none",
        "seed=-5",
        "+recipe_change=reference,none",
        f"hydra.sweep.dir={tmp_path / 's'}",
    ]
    p = run_sweep(args, tmp_path)
    assert p.returncode != 0 and "0 of 2 jobs finished" in p.stdout
    assert p.stdout.count("ConfigError: seed=-5 is invalid; valid: an integer in [0, 2**32)") == 2, p.stdout[-3000:]
    assert "ended without one" not in p.stdout
    assert json.loads((tmp_path / "s" / "sweep.json").read_text())["factors"] == ["recipe_change"]
