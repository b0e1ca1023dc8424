"""tools.branch_run: a branch resumes from its trunk's state with only the changed values different."""

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from grip.cli import main  # noqa: E402
from tools.branch_run import main as branch_main  # noqa: E402

TINY = Path(__file__).resolve().parents[1] / "configs" / "tiny.yaml"
pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def test_branch_resumes_from_the_trunk_with_the_changes(bench, tmp_path):
    from safetensors.torch import load_file

    trunk, br = tmp_path / "trunk", tmp_path / "branch"
    args = ["train", "--bench", str(bench), "--stage", "1", "--quiet"]
    assert main([*args, "--config", str(TINY), "--out", str(trunk), "--max-steps", "2"]) == 0
    with (trunk / "log.csv").open("a") as f:  # the trunk went on past its last checkpoint
        f.write("3" + (trunk / "log.csv").read_text().splitlines()[-1][1:] + "\n")
    sets = ["--set", "loss.fine_samples=8", "--set", "loss.fine_mode=both"]
    assert branch_main([str(trunk), str(br), *sets]) == 0
    card = json.loads((br / "last.json").read_text())
    assert card["step"] == 2 and card["best"] is None
    assert card["config"]["loss"]["fine_samples"] == 8 and card["config"]["loss"]["fine_mode"] == "both"
    trunk_card = json.loads((trunk / "last.json").read_text())
    assert {k: v for k, v in card["config"]["loss"].items() if k not in ("fine_samples", "fine_mode")} == {
        k: v for k, v in trunk_card["config"]["loss"].items() if k not in ("fine_samples", "fine_mode")
    }
    assert card["config"]["point"] == trunk_card["config"]["point"]
    rows = (br / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]  # the trunk's rows after its step are not copied
    assert not (br / "best.safetensors").exists()
    # grip train --resume continues the branch from the trunk's step with the branch's config
    assert main([*args, "--out", str(br), "--resume", "--max-steps", "3"]) == 0
    card = json.loads((br / "last.json").read_text())
    assert card["step"] == 3 and card["config"]["loss"]["fine_samples"] == 8
    assert card["config"]["extra"]["branched_from"] == {
        "run": str(trunk.resolve()), "step": 2, "changes": {"loss": {"fine_samples": 8, "fine_mode": "both"}},
    }  # fmt: skip
    assert set(load_file(str(br / "last.safetensors"))) == set(load_file(str(trunk / "last.safetensors")))


@pytest.fixture(scope="module")
def one_step_run(bench, tmp_path_factory):
    trunk = tmp_path_factory.mktemp("trunk")
    args = ["train", "--config", str(TINY), "--bench", str(bench), "--stage", "1", "--quiet", "--out"]
    assert main([*args, str(trunk), "--max-steps", "1"]) == 0
    return trunk


@pytest.mark.parametrize(
    "sets, what",
    [
        (["point.widths=[8, 8]"], "cannot change"),
        (["loss.no_such_key=1"], "unknown keys"),
        (["loss.fine_mode=sideways"], "fine_mode"),
        (["fine_samples=8"], "SECTION.KEY=VALUE"),
        ([], "nothing to change"),
    ],
)
def test_bad_branches_are_refused_before_anything_is_written(one_step_run, tmp_path, capsys, sets, what):
    trunk = one_step_run
    argv = [str(trunk), str(tmp_path / "b")] + [x for s in sets for x in ("--set", s)]
    assert branch_main(argv) == 2
    assert what in capsys.readouterr().out and not (tmp_path / "b").exists()
    assert branch_main([str(tmp_path / "none"), str(tmp_path / "b"), "--set", "loss.fine_samples=8"]) == 2
    (tmp_path / "b").mkdir()
    assert branch_main([str(trunk), str(tmp_path / "b"), "--set", "loss.fine_samples=8"]) == 2
