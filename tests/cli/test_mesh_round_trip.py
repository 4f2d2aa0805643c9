"""``multion episodes`` -> ``multion eval dataset.path=`` on procedural houses and on y-up, z-up and
scaled meshes, a run that contradicts the file's scene options, and the render command's
``scene.floor=`` on a two-storey house."""

from __future__ import annotations

import pytest

from tests.cli.test_cli import run_cli
from tests.sim.house_meshes import house, to_z_up

TINY_EVAL = [
    "agent=follower",
    "dataset.num_episodes=2",
    "renderer.width=32",
    "renderer.height=32",
    "task.max_steps=200",
    "progress=false",
]


@pytest.mark.slow  # episodes and eval on three mesh files: about 1.5 minutes
@pytest.mark.parametrize(
    "name,options",
    [
        ("house.glb", []),
        ("house_zup.ply", ["scene.up_axis=z"]),
        ("house_cm.obj", ["scene.scale=0.01"]),
    ],
)
def test_episodes_then_eval_on_a_mesh(tmp_path, name, options):
    mesh = {"house.glb": house(1), "house_zup.ply": to_z_up(house(1)), "house_cm.obj": house(1).apply_scale(100.0)}[
        name
    ]
    mesh.export(tmp_path / name)
    p = run_cli(
        [
            "episodes",
            "scene=mesh",
            f"scene.path={name}",
            *options,
            "dataset.num_episodes=2",
            "dataset.num_goals=1",
            "dataset.max_distance=7",
            "progress=false",
            "out=eps.json.gz",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    assert "2 1-ON episodes of split 'val' on 1 scenes" in p.stdout
    # played with the options the file records: no scene options needed
    p = run_cli(
        ["eval", "dataset.path=eps.json.gz", *TINY_EVAL, f"out={tmp_path / 'e.json'}", f"hydra.run.dir={tmp_path}"],
        tmp_path,
    )
    assert "| follower | 100.0 | 100.0 |" in p.stdout
    assert "MeshWarning" not in p.stderr
    if options:  # the run's own contradicting options are named
        p = run_cli(
            [
                "eval",
                "dataset.path=eps.json.gz",
                "scene=mesh",
                f"scene.path={name}",
                *TINY_EVAL,
                f"out={tmp_path / 'e.json'}",
                f"hydra.run.dir={tmp_path}",
            ],
            tmp_path,
            ok=False,
        )
        key = options[0].split("=")[0]
        assert p.returncode != 0 and f"was generated with {options[0]}, this run has {key}=" in p.stderr, p.stderr


@pytest.mark.slow  # episodes and eval on a mesh: about 30 s
def test_episodes_then_eval_procedural_names_another_scene_config(tmp_path):
    small = [
        "scene.min_rooms=2",
        "scene.max_rooms=2",
        "scene.min_area=30",
        "scene.max_area=40",
        "scene.num_val_scenes=1",
    ]
    run_cli(
        [
            "episodes",
            *small,
            "dataset.num_episodes=2",
            "dataset.num_goals=1",
            "progress=false",
            "out=val.json.gz",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    p = run_cli(
        ["eval", "dataset.path=val.json.gz", *TINY_EVAL, f"out={tmp_path / 'e.json'}", f"hydra.run.dir={tmp_path}"],
        tmp_path,
        ok=False,
    )
    assert p.returncode != 0 and "scene procedural/val/0 was generated with scene.min_rooms=2" in p.stderr
    assert "this run has scene.min_rooms=4" in p.stderr and "not on the navigable area" not in p.stderr
    p = run_cli(
        [
            "eval",
            "dataset.path=val.json.gz",
            *small,
            *TINY_EVAL,
            f"out={tmp_path / 'e.json'}",
            f"hydra.run.dir={tmp_path}",
        ],
        tmp_path,
    )
    assert "| follower | 100.0 | 100.0 |" in p.stdout


def test_render_picks_the_floor(tmp_path, capsys):
    # in-process (the render command's own code): composing `multion render` needs the schema's
    # simulator key, which is another change's
    from omegaconf import OmegaConf

    from multion.cli.commands import render
    from multion.cli.main import load_plugins

    load_plugins()
    house(2).export(tmp_path / "two.glb")

    def cfg(floor, out):
        return OmegaConf.create(
            {
                "scene": {"name": "mesh", "path": str(tmp_path / "two.glb"), "floor": floor},
                "renderer": {"name": "auto", "width": 32, "height": 32},
                "navigation": {},
                "split": "val",
                "index": 0,
                "num_objects": 1,
                "seed": 0,
                "out": str(tmp_path / out),
            }
        )

    render(cfg(1, "up.png"))
    out = capsys.readouterr().out
    assert "floors             floor 0 at y=0.00 m, floor 1 at y=3.00 m; this picture: floor 1" in out
    assert (tmp_path / "up.png").stat().st_size > 0
    with pytest.raises(ValueError, match=r"floor=2 is invalid .*valid: 0..1"):
        render(cfg(2, "no.png"))
