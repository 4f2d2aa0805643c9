"""``multion report``'s scrubber beside the frames: the auxiliary heads' predictions against their
labels and the map the agent read (ProjNeuralMap's crop, the oracle maps), each compared with what
the agent itself computed at that step (hooks on its modules, the heads applied here); the frames
kept in all (``frames_in_all``); the acting loop gives the same actions with the observer as
without; and the page shows the new panels in a real browser."""

from __future__ import annotations

import base64
import io
import json
import random

import numpy as np
import pytest
import torch

from multion.experiments.readout import AgentReadout, neural_map_image, oracle_image
from multion.experiments.replay import FrameChooser, ReplayRecorder, shares
from tests.experiments.test_report import browser, open_page  # noqa: F401 - the browser fixture
from tests.train.test_trainer import tiny_cfg

AUX = ("observed", "direction", "distance")


def _world(tmp_path, agent: str, episodes: int = 3) -> dict:
    over = {"dataset": {"num_episodes": episodes, "num_goals": 2, "max_distance": 4.0}, "task": {"max_steps": 10}}
    cfg = tiny_cfg(tmp_path, agent=agent, **over)
    cfg["metrics"] = {k: {"name": k} for k in ("success", "progress", "spl", "ppl", "episode_length")}
    return {k: cfg[k] for k in ("scene", "renderer", "sensors", "metrics", "dataset", "task")} | {"agent": cfg["agent"]}


def _decode(uri: str) -> np.ndarray:
    from PIL import Image

    assert uri.startswith("data:image/png;base64,")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(uri.split(",", 1)[1]))).convert("RGB"))


def play(tmp_path, agent: str, episodes: int = 2, chooser=None):
    """Play ``agent`` (random weights, one env) through a recording env with a readout; beside it,
    what the agent computed, caught by hooks: per act call the observations, the features and
    the crops f_m read."""
    from multion.agents.build import build_agent
    from multion.losses import AUX_LOSSES
    from multion.sim.envs.env import make_vector_env
    from multion.train.acting import PolicyActor
    from multion.train.evaluate import evaluate

    world = _world(tmp_path, agent, episodes)
    env = make_vector_env({k: v for k, v in world.items() if k != "agent"}, num_envs=1, split="val")
    policy = build_agent(world["agent"], env.single_observation_space, env.camera, seed=0).eval()
    with torch.no_grad():  # never FOUND: episodes run to the step limit, the map fills, targets come in view
        policy.actor.bias[0] = -10.0
    torch.manual_seed(0)
    heads = torch.nn.ModuleDict(
        {k: AUX_LOSSES.get(k)(AUX_LOSSES.make_config(k, {"name": k}), policy.feature_size) for k in AUX}
    ).eval()
    seen = {"obs": [], "features": [], "crops": []}
    policy.register_forward_pre_hook(lambda m, args: seen["obs"].append({k: v.clone() for k, v in args[0].items()}))
    policy.register_forward_hook(lambda m, args, out: seen["features"].append(out.features[0].clone()))
    if hasattr(policy, "map_encoder") and agent == "proj_neural_map":
        policy.map_encoder.register_forward_pre_hook(lambda m, args: seen["crops"].append(args[0].clone()))
    actor = PolicyActor(policy, 1, torch.device("cpu"))
    readout = AgentReadout(policy, heads)
    actor.observer = readout
    recorder = ReplayRecorder(env, chooser or FrameChooser(per_outcome=10), 32, readout=readout)
    rows = evaluate(recorder, actor, episodes, progress=False)
    recorder.finish_frames()
    return rows, recorder, seen, heads


def _episode_steps(rows, recorder):
    """``(key, first act call, length)`` of each episode with frames, in the order played (one env)."""
    from multion.experiments.replay import episode_key

    out, t = [], 0
    for r in rows:
        key = episode_key(r)
        n = len(recorder.paths[key]["actions"])
        if key in recorder.frames:
            out.append((key, t, n))
        t += n
    return out


@pytest.mark.parametrize("agent", ["proj_neural_map", "oracle_map", "oracle_ego_map"])
def test_the_scrubber_shows_the_agents_own_heads_labels_and_map(tmp_path, agent):
    rows, recorder, seen, heads = play(tmp_path, agent)
    episodes = _episode_steps(rows, recorder)
    assert episodes and len(seen["features"]) == sum(len(p["actions"]) for p in recorder.paths.values())
    for key, t0, n in episodes:
        frames = recorder.frames[key]
        assert len(frames["images"]) == n == len(frames["map"]["images"])
        assert [h["name"] for h in frames["aux"]] == list(AUX)
        for head in frames["aux"]:
            label_key = heads[head["name"]].label_key
            right = counted = 0
            for t, step in enumerate(head["steps"]):
                with torch.no_grad():
                    probs = torch.softmax(heads[head["name"]].head(seen["features"][t0 + t]), -1)[0]
                label = int(seen["obs"][t0 + t][label_key].reshape(-1)[0])
                pred = int(probs.argmax())
                p_label = f"{float(probs[label]):.2f}" if label >= 0 else "–"
                assert step == [pred, f"{float(probs[pred]):.2f}", label, p_label], (head["name"], t)
                counted += label >= 0
                right += label >= 0 and pred == label
            if counted:
                assert f"right on {right} of {counted} labelled steps" in head["summary"]
        maps = [_decode(u) for u in frames["map"]["images"]]
        if agent == "proj_neural_map":
            crops = [seen["crops"][t0 + t][0].amax(0).numpy() for t in range(n)]
            vmax = max(float(c.max()) for c in crops)
            assert vmax > 0  # the agent wrote what it saw
            for t in range(n):
                assert np.array_equal(maps[t], neural_map_image(crops[t], vmax)), t
            assert frames["map"]["kind"] == "neural_map"
        else:
            for t in range(n):
                codes = seen["obs"][t0 + t][agent][0, 0].numpy()  # (S, S, C) the agent read at that step
                assert np.array_equal(maps[t], oracle_image(codes, agent)), t
            assert frames["map"]["kind"] == agent


def test_the_oracle_map_colours_its_codes():
    codes = np.zeros((5, 5, 2), np.uint8)
    codes[0, 0] = (1, 0)
    codes[0, 1] = (2, 0)
    codes[4, 4] = (1, 1 + 3)  # a yellow object on a free cell
    img = oracle_image(codes, "oracle_map")
    assert tuple(img[0, 0]) == (200, 200, 200) and tuple(img[0, 1]) == (96, 96, 96)
    assert tuple(img[4, 4]) == (255, 237, 0) and tuple(img[2, 2]) == (255, 255, 255)  # the agent


def test_the_observer_leaves_the_actions_as_they_were(tmp_path):
    """The same agent, the same episodes: with the observer (forward + argmax) the rows are those
    of the plain ``Policy.act`` path."""
    from multion.agents.build import build_agent
    from multion.sim.envs.env import make_vector_env
    from multion.train.acting import PolicyActor
    from multion.train.evaluate import evaluate

    world = _world(tmp_path, "proj_neural_map", 4)
    out = []
    for observe in (False, True):
        env = make_vector_env({k: v for k, v in world.items() if k != "agent"}, num_envs=2, split="val")
        policy = build_agent(world["agent"], env.single_observation_space, env.camera, seed=1).eval()
        actor = PolicyActor(policy, 2, torch.device("cpu"))
        if observe:
            actor.observer = AgentReadout(policy)
        out.append(evaluate(env, actor, 4, progress=False))
    assert json.dumps(out[0], default=str) == json.dumps(out[1], default=str)


def test_frames_in_all_spread_over_the_ways_of_ending():
    assert shares(5, {"a": 1, "b": 10, "c": 10}) == {"a": 1, "b": 2, "c": 2}
    assert shares(4, {"a": 1, "b": 10, "c": 10}) == {"a": 1, "b": 2, "c": 1}
    assert shares(20, {"a": 3, "b": 4}) == {"a": 3, "b": 4}
    ends = ["success", "time_limit", "wrong_found"]
    rng = random.Random(0)
    for trial in range(200):
        total, n = rng.randint(0, 12), rng.randint(1, 40)
        seq = [rng.choice(ends[: rng.randint(1, 3)]) for _ in range(n)]
        rows = [
            {"episode_id": f"e{i}", "scene_id": "s", "found_log": {"end": e, "found_steps": [], "wrong_found_goal": -1}}
            for i, e in enumerate(seq)
        ]
        chooser, kept = FrameChooser(total=total, named={"e0"}), set()
        for r in rows:
            if chooser.wants(r):
                kept.add(r["episode_id"])
            kept -= {k[1] for k in chooser.discard()}
            assert len(kept) <= total + 1 + len(ends)  # never many more than it will keep
        kept -= {k[1] for k in chooser.final()}
        from multion.train.evaluate import episode_end

        counts = {}
        for r in rows[1:]:
            end = episode_end(r)[1]
            counts[end] = counts.get(end, 0) + 1
        want = shares(total, counts)
        expect = {"e0"}
        for end, k in want.items():  # the first of each way, as many as its share
            expect |= set([r["episode_id"] for r in rows[1:] if episode_end(r)[1] == end][:k])
        assert kept == expect, (trial, total, seq)
        assert len(kept) == 1 + min(total, n - 1)


def test_frames_in_all_keeps_that_many_and_drops_the_rest(tmp_path):
    rows, recorder, _, _ = play(tmp_path, "oracle_ego_map", episodes=4, chooser=FrameChooser(total=2))
    assert len(recorder.frames) == 2 and len(recorder.paths) == 4


def test_the_new_panels_in_a_browser(browser, tmp_path):  # noqa: F811
    from multion.experiments.report import build_page, read_evaluation_file, write_page
    from multion.train.evaluate import leg_success, summarize, write_json

    for agent in ("proj_neural_map", "oracle_map"):
        rows, recorder, seen, heads = play(tmp_path / agent, agent, episodes=2)
        path = tmp_path / f"{agent}.json"
        write_json(str(path), {"agent": agent, "summary": summarize(rows), "legs": leg_success(rows), "episodes": rows})
        ev = read_evaluation_file(str(path))
        ev.replay = {"paths": recorder.paths, "frames": recorder.frames, "scenes": recorder.scenes, "differs": []}
        write_page(str(tmp_path / f"{agent}.html"), build_page(ev))
        page, requests, errors, _ = open_page(browser, str(tmp_path / f"{agent}.html"))
        assert requests == [] and errors == []
        key, t0, n = _episode_steps(rows, recorder)[0]
        page.click(f'#episodes tbody tr[data-key="{key[0]}|{key[1]}"]')
        page.wait_for_selector("#detail .map-panel img.agent-map")
        assert page.eval_on_selector("#detail img.agent-map", "i => i.complete && i.naturalWidth > 0")
        assert ("ProjNeuralMap" if agent == "proj_neural_map" else "oracle map") in page.inner_text(
            "#detail .map-panel figcaption"
        )
        last = n - 1
        page.fill("#detail .scrub input", str(last))
        page.dispatch_event("#detail .scrub input", "input")
        assert page.get_attribute("#detail img.agent-map", "src") == recorder.frames[key]["map"]["images"][last]
        for name in AUX:  # the cells at the last step are the heads' own outputs on the agent's features
            cells = page.eval_on_selector(
                f'#detail table.aux tr[data-head="{name}"]', "tr => Array.from(tr.cells).map(c => c.textContent)"
            )
            with torch.no_grad():
                probs = torch.softmax(heads[name].head(seen["features"][t0 + last]), -1)[0]
            label = int(seen["obs"][t0 + last][heads[name].label_key].reshape(-1)[0])
            assert cells[:3] == [name, str(int(probs.argmax())), f"{float(probs.max()):.2f}"]
            assert cells[3] == (str(label) if label >= 0 else "not observed")
        page.screenshot(path=str(tmp_path / f"{agent}.png"), full_page=True)
        assert errors == []


SMALL = [
    "dataset.num_episodes=3",
    "dataset.num_goals=2",
    "dataset.max_distance=4.0",
    "scene.min_rooms=2",
    "scene.max_rooms=2",
    "scene.num_val_scenes=1",
    "renderer.width=32",
    "renderer.height=32",
    "task.max_steps=60",
    "num_envs=2",
    "progress=false",
]


@pytest.mark.slow  # an eval and a report as subprocesses: about 35 s
def test_a_non_learned_agents_eval_file_replays_without_a_checkpoint(tmp_path):
    """``multion report eval=<follower's file>`` plays it again from the file alone (paths for every
    episode, frames for ``frames_in_all`` of them, the same numbers); ``agent=random`` plays one;
    ``frames_per_outcome`` with ``frames_in_all`` is refused naming both."""
    from tests.run_multion import run_multion

    run_multion(["eval", "agent=follower", *SMALL, f"out={tmp_path}/f.json"], tmp_path, ok=True)
    p = run_multion(
        ["report", f"eval={tmp_path}/f.json", "frames_in_all=2", "progress=false", f"out={tmp_path}/f.html"],
        tmp_path,
        ok=True,
    )
    assert "differs" not in p.stdout and "frames of 2" in p.stdout
    page = (tmp_path / "f.html").read_text()
    data = json.loads(page.split('id="report-data">', 1)[1].split("</script>", 1)[0])
    side = data["sides"][0]
    assert side["replayed"] and len(side["paths"]) == 3 and len(side["frames"]) == 2
    assert all("map" not in f and "aux" not in f for f in side["frames"].values())  # a follower has neither
    run_multion(
        ["report", "agent=random", *SMALL, f"out={tmp_path}/r.html", f"eval_out={tmp_path}/r.json"], tmp_path, ok=True
    )
    assert len(json.loads((tmp_path / "r.json").read_text())["episodes"]) == 3
    p = run_multion(
        ["report", f"eval={tmp_path}/f.json", "frames_in_all=2", "frames_per_outcome=1", f"out={tmp_path}/x.html"],
        tmp_path,
    )
    assert p.returncode != 0 and "frames_per_outcome=1 and frames_in_all=2: give one of them" in p.stdout + p.stderr
    p = run_multion(["report", f"eval={tmp_path}/f.json", "replay=false", f"out={tmp_path}/t.html"], tmp_path, ok=True)
    assert "frames and paths are unavailable" in (tmp_path / "t.html").read_text()
