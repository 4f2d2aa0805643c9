"""A lesion study of a grid's records: one lesion record per (weights, lesion) that applies, read
back on a rerun, refused under other settings; the intact arm equals ``multion eval`` of the same
weights; the table pairs each lesion with the intact arm."""

from __future__ import annotations

import json

import pytest

from tests.run_multion import run_multion

SETTINGS = {"split": "val", "num_episodes": 3, "num_envs": 2, "seed": 0, "precision": "fp32", "deterministic": True}
LESIONS = ["intact", "map_off", "memory_window:2"]


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    """Two tiny trained jobs (no_map, proj_neural_map) written as a grid's records with weights."""
    from multion.experiments.records import write_record
    from multion.train.trainer import Trainer
    from tests.train.test_trainer import tiny_cfg

    root = tmp_path_factory.mktemp("lesion_grid")
    for agent in ("no_map", "proj_neural_map"):
        cfg = tiny_cfg(root / agent, agent=agent, aux=(), total_steps=12)
        res = Trainer(cfg).train()
        write_record(
            str(root / "records"),
            f"{agent}-s0",
            config=cfg,
            result=res,
            factors={"agent": agent, "seed": "0"},
            checkpoint=res["checkpoint"],
            weights=True,
        )
    return root / "records"


def test_a_study_writes_one_record_per_applicable_lesion_and_a_rerun_reads_them_back(records, tmp_path):
    from multion.experiments.lesion_study import (
        LESION_FORMAT,
        lesion_table_markdown,
        read_lesion_file,
        run_study,
        sha256_of,
    )

    out = tmp_path / "lesions"
    log = []
    files = run_study(str(records), str(out), LESIONS, SETTINGS, progress=False, log=log.append)
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "no_map-s0--intact.json",
        "no_map-s0--memory_window_2.json",
        "proj_neural_map-s0--intact.json",
        "proj_neural_map-s0--map_off.json",
        "proj_neural_map-s0--memory_window_2.json",
    ]
    assert any("not applicable, not played: 1 (e.g. map_off x no_map-s0)" in m for m in log)
    rec = read_lesion_file(str(out / "proj_neural_map-s0--map_off.json"))
    assert rec["format"] == LESION_FORMAT and rec["lesion"] == "map_off" and rec["settings"] == SETTINGS
    assert rec["weights_sha256"] == sha256_of(str(records / "proj_neural_map-s0.weights.pt"))
    assert rec["machine"]["precision"] == "fp32" and len(rec["episodes"]) == 3
    assert [leg["reached"] for leg in rec["legs"]["legs"]] == [3]  # 1-ON: one leg, all episodes

    # the intact arm is what `multion eval` gives for the same weights and episodes
    p = run_multion(
        [
            "eval",
            f"checkpoint={records / 'proj_neural_map-s0.weights.pt'}",
            "dataset.split=val",
            "dataset.num_episodes=3",
            "num_envs=2",
            "precision=fp32",
            "progress=false",
            f"out={tmp_path / 'e.json'}",
        ],
        tmp_path,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    assert "per leg: goal 1" in p.stdout
    ev = json.loads((tmp_path / "e.json").read_text())
    intact = read_lesion_file(str(out / "proj_neural_map-s0--intact.json"))
    key = ("episode_id", "success", "episode_length")
    assert [[r[k] for k in key] for r in ev["episodes"]] == [[r[k] for k in key] for r in intact["episodes"]]
    assert ev["lesion"] == "intact" and ev["legs"]["legs"][0]["reached"] == 3
    # the eval file says what was played: the checkpoint's agent and env, and the weights' sha256
    assert ev["config"]["agent"]["name"] == "proj_neural_map" and ev["config"]["task"]["max_steps"] == 12
    assert ev["config"]["dataset"]["num_goals"] == 1 and ev["config"]["dataset"]["split"] == "val"
    assert ev["checkpoint_sha256"] == intact["weights_sha256"]
    assert ev["machine"]["precision"] == "fp32" and "cpu_flags" in ev["machine"]  # where and how it played

    # a rerun plays nothing again
    before = {n: (out / n).stat().st_mtime_ns for n in names}
    log.clear()
    again = run_study(str(records), str(out), LESIONS, SETTINGS, progress=False, log=log.append)
    assert sum("played already" in m for m in log) == 5 and {n: (out / n).stat().st_mtime_ns for n in names} == before
    assert [f["summary"] for f in again] == [f["summary"] for f in files]
    with pytest.raises(ValueError, match=r"was played with .*'num_episodes': 3.*'num_episodes': 4.*remove the file"):
        run_study(str(records), str(out), LESIONS, dict(SETTINGS, num_episodes=4), progress=False, log=log.append)

    table = lesion_table_markdown(files, LESIONS)
    rows = [line for line in table.splitlines() if line.startswith("| proj_neural_map-s0 | map_off |")]
    assert len(rows) == 1 and rows[0].count(" [") == 3  # ΔSuccess, ΔProgress, ΔFOUND again, with intervals
    assert "| agent=proj_neural_map | memory_window:2 | 1 |" in table


def test_the_shards_split_the_plan_evenly_when_a_seeds_records_are_played_already():
    """Eight records alternating seed 3 / seed 4 under five lesions, two shards: the shards are
    disjoint and cover the plan, and when seed 3's records are played already each shard has half
    of what is left (10 and 10; every other job of the plan gave one shard all 20), and so when
    seed 4's are. The split is the plan's alone, so it does not change with what is played."""
    from multion.experiments.lesion_study import plan, shard_of_plan
    from multion.train.lesions import lesion_names

    records = [{"job": f"arm{k // 2}-s{3 + k % 2}", "config": {"agent": {"name": "proj_neural_map"}}} for k in range(8)]
    lesions = lesion_names(["intact", "map_off", "map_memoryless", "memory_window:16", "memory_window:64"])
    jobs = plan(records, lesions)
    assert len(jobs) == 40
    shards = [shard_of_plan(jobs, records, lesions, i, 2) for i in range(2)]
    keys = [[(lesion.name, rec["job"]) for lesion, rec in shard] for shard in shards]
    assert sorted(keys[0] + keys[1]) == sorted((lesion.name, rec["job"]) for lesion, rec in jobs)
    assert not set(keys[0]) & set(keys[1])
    for played in ("-s3", "-s4"):
        left = [sum(not rec["job"].endswith(played) for _, rec in shard) for shard in shards]
        assert left == [10, 10], played
    assert [sum(not rec["job"].endswith("-s3") for _, rec in jobs[i::2]) for i in range(2)] == [0, 20]
    # three shards: as even as 40 jobs allow, each record's lesions spread over all three
    sizes = [len(shard_of_plan(jobs, records, lesions, i, 3)) for i in range(3)]
    assert sorted(sizes) == [13, 13, 14]


def test_the_lesion_table_pairs_the_found_again_count_by_hand():
    """The FOUND-at-a-found-goal lapses of a lesioned arm against the intact one, paired by episode
    (in another order): their counts, and the paired t-interval of the per-episode indicator."""
    from scipy import stats

    from multion.experiments.lesion_study import lesion_table_markdown
    from multion.experiments.paired import found_again

    def ep(i, end, found, wrong=None):
        log = {"end": end, "found_steps": found, "wrong_found_goal": wrong}
        row = {"scene_id": "s", "episode_id": str(i), "success": float(end == "success"), "progress": len(found) / 3}
        row.update(spl=row["success"], ppl=0.5, episode_length=20)
        return {**row, "found_log": log}

    again, later = ("wrong_found", [4], 0), ("wrong_found", [4], 2)
    intact = [ep(0, *again), ep(1, *again), ep(2, *later), ep(3, "time_limit", [4]), ep(4, "success", [4, 9, 12])]
    lesioned = [ep(4, "success", [4, 9, 12]), ep(3, *again), ep(2, *again), ep(1, *later), ep(0, *again)]
    assert found_again(intact).tolist() == [1, 1, 0, 0, 0]

    def file(lesion, rows):
        from multion.train.evaluate import found_breakdown, leg_success, summarize

        played = {"summary": summarize(rows), "legs": leg_success(rows, 3), "breakdown": found_breakdown(rows)}
        return {"job": "pnm-s0", "lesion": lesion, "factors": {"seed": "0"}, "episodes": rows, **played}

    table = lesion_table_markdown([file("intact", intact), file("map_off", lesioned)], ["intact", "map_off"])
    row = next(ln for ln in table.splitlines() if ln.startswith("| pnm-s0 | map_off |"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    # paired by episode id: d = (0, -1, +1, +1, 0) -> +1 of 5 = +20 points, sd sqrt(0.7)
    half = 100 * stats.t.ppf(0.975, 4) * 0.7**0.5 / 5**0.5
    assert cells[8] == "3 / 1" and cells[-1] == f"+20.0 [{20 - half:+.1f}, {20 + half:+.1f}]"
    intact_row = next(ln for ln in table.splitlines() if ln.startswith("| pnm-s0 | intact |"))
    assert [c.strip() for c in intact_row.split("|")[1:-1]][8] == "2 / 1"


def test_the_lesion_command_refuses_what_it_cannot_play(records, tmp_path):
    p = run_multion(["lesion", f"records={records}", "lesions=[map_of]", f"out_dir={tmp_path}"], tmp_path)
    assert p.returncode != 0 and "lesion=map_of is unknown; valid: intact, map_off" in p.stderr
    p = run_multion(["lesion", f"records={tmp_path}", "lesions=[intact]", f"out_dir={tmp_path / 'x'}"], tmp_path)
    assert p.returncode != 0 and "the folder holds no job record" in p.stderr
    p = run_multion(
        ["eval", "agent=random", "lesion=map_off", "dataset.num_episodes=1", f"out={tmp_path / 'r.json'}"], tmp_path
    )
    assert p.returncode != 0 and "lesion=map_off lesions a learned agent: give checkpoint=" in p.stderr


def test_a_video_plays_a_lesioned_agent_and_refuses_a_lesion_it_does_not_take(records, tmp_path):
    pnm, no_map = records / "proj_neural_map-s0.weights.pt", records / "no_map-s0.weights.pt"
    common = ["episode=0", "max_steps=4", "strip=null", f"out={tmp_path / 'v.gif'}"]
    p = run_multion(["video", f"checkpoint={pnm}", "lesion=map_off", *common], tmp_path)
    assert p.returncode == 0, p.stderr[-2000:]
    assert (tmp_path / "v.gif").read_bytes()[:3] == b"GIF"
    p = run_multion(["video", f"checkpoint={no_map}", "lesion=map_memoryless", *common], tmp_path)
    assert p.returncode != 0 and "lesion=map_memoryless does not apply to agent no_map" in p.stderr


def test_a_sampled_evaluation_repeats_for_a_seed(records, tmp_path):
    """``deterministic=false``: the actions are sampled from ``seed``; the same command twice plays
    the same episodes step for step."""
    out = []
    for i in range(2):
        p = run_multion(
            [
                "eval",
                f"checkpoint={records / 'proj_neural_map-s0.weights.pt'}",
                "deterministic=false",
                "seed=0",
                "dataset.num_episodes=3",
                "num_envs=2",
                "precision=fp32",
                "progress=false",
                f"out={tmp_path / f'{i}.json'}",
            ],
            tmp_path,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        out.append(json.loads((tmp_path / f"{i}.json").read_text())["episodes"])
    assert out[0] == out[1]
