"""Training: a tiny-config overfit whose loss falls, and the train / resume / eval commands end to end."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from grip.cli import main  # noqa: E402
from grip.data.toy import toy_pair  # noqa: E402
from grip.errors import GripInputError  # noqa: E402
from model.config import TrainConfig, load_config  # noqa: E402
from model.data import prepare_sample  # noqa: E402
from model.inference import torch_inputs  # noqa: E402
from model.stage1 import Stage1Net  # noqa: E402
from model.train import LOG_FIELDS, CsvLog, Stage1Training, drop_jsonl_after, target_tensors  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "tiny.yaml"
pytestmark = [pytest.mark.torch, pytest.mark.usefixtures("one_torch_thread")]


def test_tiny_overfit_loss_falls(assert_overfits):
    torch.manual_seed(0)
    cfg = load_config(TINY)
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=0)
    sample = prepare_sample(rgb, depth, cloud, K, T, cfg, train=True, rng=np.random.default_rng(0))
    wrapper = Stage1Training(Stage1Net(cfg))
    opt = torch.optim.Adam(wrapper.parameters(), lr=1e-3)
    inputs, targets = torch_inputs(sample), target_tensors(sample)
    assert_overfits(lambda: wrapper(inputs, targets), opt, 40)


def test_train_resume_eval_commands(bench, tmp_path):
    run = tmp_path / "run"
    args = [
        "train",
        "--config",
        str(TINY),
        "--bench",
        str(bench),
        "--stage",
        "1",
        "--out",
        str(run),
        "--quiet",
    ]
    assert main([*args, "--max-steps", "3"]) == 0
    card = json.loads((run / "last.json").read_text())
    assert card["step"] == 3 and card["epoch"] == 0 and card["epoch_step"] == 3
    assert card["config"]["point"]["neighbor_limits"] == [24, 24]
    assert (run / "best.safetensors").is_file() and (run / "log.csv").is_file()
    rows = (run / "log.csv").read_text().splitlines()
    assert rows[0].startswith("step,epoch,loss") and len(rows) == 4
    from safetensors.torch import load_file

    assert any(k.startswith("optim.") for k in load_file(str(run / "last.safetensors")))
    assert main([*args, "--resume", "--max-steps", "6"]) == 0
    card = json.loads((run / "last.json").read_text())
    assert card["step"] == 6 and card["epoch"] == 1 and card["epoch_step"] == 2
    assert len((run / "log.csv").read_text().splitlines()) == 7  # appended, not restarted
    assert main([*args, "--resume"]) == 0  # to the end of the run's 2 epochs of 4 pairs
    assert json.loads((run / "last.json").read_text())["step"] == 8
    assert main([*args, "--resume", "--epochs", "3"]) == 0  # a finished run extended by one epoch
    card = json.loads((run / "last.json").read_text())
    assert (card["step"], card["config"]["train"]["epochs"]) == (12, 3)
    assert main([*args, "--resume", "--epochs", "0"]) == 2
    # --init into a config with the fine context: the new layers start at zero, the rest from the run
    ctx = tmp_path / "ctx.yaml"
    ctx.write_text(f"base: {TINY}\nname: tiny-ctx\ntransformer:\n  fine_context: true\n"
                   "train:\n  context_lr_scale: 10.0\n")  # fmt: skip
    init_args = ["train", "--config", str(ctx), "--bench", str(bench), "--stage", "1", "--quiet"]
    assert main([*init_args, "--out", str(tmp_path / "ctx"), "--init", str(run), "--max-steps", "1"]) == 0
    assert "model.img_ctx.weight" in load_file(str(tmp_path / "ctx" / "last.safetensors"))
    groups = json.loads((tmp_path / "ctx" / "last.json").read_text())["optimizer"]["param_groups"]
    assert len(groups) == 2 and groups[1]["lr"] == pytest.approx(10 * groups[0]["lr"])  # the context layers
    wide = tmp_path / "wide.yaml"
    wide.write_text(f"base: {TINY}\nname: tiny-wide\ntransformer:\n  d_model: 48\n")
    bad = ["train", "--config", str(wide), "--bench", str(bench), "--stage", "1", "--quiet", "--init",
           str(run)]  # fmt: skip
    assert main([*bad, "--out", str(tmp_path / "wide"), "--max-steps", "1"]) == 2
    # --init-partial: the tensors of another shape keep their initialisation (test_init_weights_partial)
    assert main([*bad, "--init-partial", "--out", str(tmp_path / "wide"), "--max-steps", "1"]) == 0
    no_init = [*bad[:-2], "--init-partial", "--out", str(tmp_path / "x"), "--max-steps", "1"]
    assert main(no_init) == 2  # --init-partial without --init
    no_init = [*bad[:-2], "--init-skip", "transformer.", "--out", str(tmp_path / "x"), "--max-steps", "1"]
    assert main(no_init) == 2  # --init-skip without --init
    out = tmp_path / "eval.json"
    assert main(["eval", "--checkpoint", str(run), "--bench", str(bench), "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res) >= {"mean", "scenes", "rr_curve", "pairs", "config"}
    assert set(res["mean"]) >= {"IR", "FMR", "RR", "RRE", "RTE"}
    assert len(res["pairs"]) == 2 and set(res["scenes"]) == {"toy-a", "toy-b"}
    assert list(res["rr_curve"]) == [str(t) for t in range(2, 11)]
    # the matching sweep scores the checkpoint's own setting as grip eval does (one pair per scene here)
    sweep = [sys.executable, str(ROOT / "benchmarks" / "matching_sweep.py"), str(run), "--bench", str(bench),
             "--split", "test", "--pairs", "0"]  # fmt: skip
    k = load_config(TINY).matching.coarse_k
    done = subprocess.run([*sweep, "--grid", f"coarse_k=1,{k}", "--json", str(tmp_path / "sweep.json")],
                          capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "sweep.json").read_text())["rows"]
    assert [r["coarse_k"] for r in rows] == [1, k] and rows[1]["pairs"] == 2
    assert rows[1]["IR"] == pytest.approx(res["mean"]["IR"]) and rows[1]["RR"] == pytest.approx(
        res["mean"]["RR"]
    )
    # pose settings sweep too: the checkpoint's own (no coarse prior) again equals grip eval
    done = subprocess.run([*sweep, "--grid", "pnp.coarse_prior=0,1", "--json", str(tmp_path / "sweep2.json")],
                          capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "sweep2.json").read_text())["rows"]
    assert [r["pnp.coarse_prior"] for r in rows] == [0, 1]
    assert rows[0]["IR"] == pytest.approx(res["mean"]["IR"]) and rows[0]["RR"] == pytest.approx(
        res["mean"]["RR"]
    )
    # guided passes sweep in their text form, scored as grip eval --guided scores them
    guided_json = tmp_path / "eval-guided.json"
    assert main(["eval", "--checkpoint", str(run), "--bench", str(bench), "--split", "test", "--guided",
                 "none:32", "--json", str(guided_json)]) == 0  # fmt: skip
    done = subprocess.run([*sweep, "--grid", "guided=off,none:32", "--json", str(tmp_path / "sweep4.json")],
                          capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = json.loads((tmp_path / "sweep4.json").read_text())["rows"]
    assert [r["guided"] for r in rows] == ["off", "none:32"]
    assert rows[0]["IR"] == pytest.approx(res["mean"]["IR"])
    assert rows[1]["IR"] == pytest.approx(json.loads(guided_json.read_text())["mean"]["IR"])
    bad = subprocess.run([*sweep, "--grid", "coarse_kk=1"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and "coarse_kk" in bad.stderr
    bad = subprocess.run([*sweep, "--grid", "guided=0:4"], capture_output=True, text=True, cwd=ROOT)
    assert bad.returncode != 0 and "guided" in bad.stderr and "Traceback" not in bad.stderr
    # --shard picks the pairs grip eval --shard picks
    shard_json = tmp_path / "eval-shard.json"
    assert main(["eval", "--checkpoint", str(run), "--bench", str(bench), "--split", "test", "--shard", "1/2",
                 "--json", str(shard_json)]) == 0  # fmt: skip
    done = subprocess.run([*sweep, "--shard", "1/2", "--json", str(tmp_path / "sweep3.json")],
                          capture_output=True, text=True, cwd=ROOT)  # fmt: skip
    assert done.returncode == 0, done.stderr
    (row,) = json.loads((tmp_path / "sweep3.json").read_text())["rows"]
    one = json.loads(shard_json.read_text())
    assert row["pairs"] == len(one["pairs"]) == 1 and row["IR"] == pytest.approx(one["mean"]["IR"])
    # two shards merged give the same table as one run
    from model.commands_eval import merge

    shards = []
    for i in range(2):
        shards.append(tmp_path / f"shard{i}.json")
        ev = [
            "eval",
            "--checkpoint",
            str(run),
            "--bench",
            str(bench),
            "--shard",
            f"{i}/2",
            "--json",
            str(shards[-1]),
        ]
        assert main(ev) == 0
    merged = merge(tmp_path / "merged.json", shards)
    assert merged["mean"] == res["mean"] and len(merged["pairs"]) == 2
    # the published half-precision card loads and gives nearly the same features
    from model.inference import load_checkpoint
    from tools.publish import publish

    weights = publish(run, tmp_path / "pub" / "tiny", half=True, data="toy bench", command="grip train ...",
                      evals={"toy_test": tmp_path / "merged.json"})  # fmt: skip
    assert weights == tmp_path / "pub" / "tiny.safetensors"
    full, cfg, _ = load_checkpoint(run)  # the run folder: its best checkpoint, as published
    half, _, card = load_checkpoint(weights)
    assert card["dtype"] == "float16" and len(card["sha256"]) == 64 and card["name"] == "tiny"
    from export.bundle import model_info

    assert model_info(card, weights, "config-name")["name"] == "tiny"  # a bundle names the published model
    assert card["data"] == "toy bench" and card["evaluations"]["toy_test"]["mean"] == merged["mean"]
    settings = {"coarse_k": 1, "fine_min_similarity": 0.3, "pnp.reprojection_error": 11.0,
                "guided": [[None, 32.0], [32.0, 16.0]]}  # fmt: skip
    tuned = publish(run, tmp_path / "pub" / "tuned", matching=settings)
    _, tuned_cfg, tuned_card = load_checkpoint(tuned)
    assert (tuned_cfg.matching.coarse_k, tuned_cfg.matching.fine_min_similarity) == (1, 0.3)
    assert tuned_cfg.matching.guided == ((None, 32.0), (32.0, 16.0))
    assert tuned_cfg.pnp.reprojection_error == 11.0 and tuned_cfg.pnp.coarse_prior == cfg.pnp.coarse_prior
    assert tuned_card["matching_changed"]["coarse_k"] == [cfg.matching.coarse_k, 1]
    assert tuned_card["matching_changed"]["pnp.reprojection_error"] == [cfg.pnp.reprojection_error, 11.0]
    # a run initialised from the published card: its lineage names the parent, the parent's lineage first
    child = publish(run, tmp_path / "pub" / "child", parent=tmp_path / "pub" / "tiny.json")
    grandchild = publish(run, tmp_path / "pub" / "grandchild", parent=child.with_suffix(".json"))
    lineage = json.loads(grandchild.with_suffix(".json").read_text())["lineage"]
    assert [e["name"] for e in lineage] == ["tiny", "child"] and lineage[0]["step"] == card["step"]
    assert lineage[0]["data"] == "toy bench" and "commit" in lineage[0]
    with pytest.raises(GripInputError):
        publish(run, tmp_path / "pub" / "bad", matching={"coarse_kk": 1})
    with pytest.raises(GripInputError):
        publish(run, tmp_path / "pub" / "bad", matching={"pnp.reprojection_errr": 1})
    with pytest.raises(GripInputError):
        publish(run, tmp_path / "pub" / "bad", matching={"guided": [[0, 4]]})
    assert not (tmp_path / "pub" / "bad.safetensors").exists()
    rgb, depth, cloud, K, T = toy_pair(128, 160, seed=9)
    sample = prepare_sample(rgb, depth, cloud, K, T, cfg, train=False, rng=np.random.default_rng(0))
    with torch.no_grad():
        a = full(*torch_inputs(sample))
        b = half(*torch_inputs(sample))
    for x, y in zip(a, b):
        assert float((x - y).abs().max()) < 0.05
    # registration without ground truth or depth (what `grip register --checkpoint` runs)
    from model.inference import register_arrays

    reg = register_arrays(full, cfg, rgb, cloud, K)
    assert reg.pixels.shape == (len(reg.scores), 2) and reg.points.shape == (len(reg.scores), 3)
    assert len(reg.scores) > 0 and np.all(np.diff(reg.scores) <= 0)


def test_calibration_fills_neighbor_limits(bench, tmp_path):
    cfg_path = tmp_path / "cfg.yaml"
    cfg_path.write_text(TINY.read_text().replace("neighbor_limits: [24, 24]", "neighbor_limits: null"))
    run = tmp_path / "run"
    assert main(["train", "--config", str(cfg_path), "--bench", str(bench), "--out", str(run), "--quiet",
                 "--max-steps", "1"]) == 0  # fmt: skip
    limits = json.loads((run / "config.json").read_text())["point"]["neighbor_limits"]
    assert len(limits) == 2 and all(isinstance(x, int) and x > 1 for x in limits)


@pytest.mark.slow
def test_ddp_two_processes(bench, tmp_path):
    """2 ranks, with gradient accumulation over 2 pairs (the first micro-step under DDP's no_sync)."""
    run = tmp_path / "ddp"
    config = tmp_path / "tiny-acc2.yaml"
    config.write_text(f"base: {TINY}\nname: tiny-acc2\ntrain:\n  accumulate: 2\n")
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29533",
           "-m", "grip.cli", "train", "--config", str(config), "--bench", str(bench), "--out", str(run),
           "--quiet", "--max-steps", "2"]  # fmt: skip
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-4000:]
    card = json.loads((run / "last.json").read_text())
    assert card["step"] == 2 and card["config"]["train"]["accumulate"] == 2
    assert "world 2" in res.stderr


def test_sigterm_stops_after_the_step_and_saves_last(bench, tmp_path):
    """A trainer sent SIGTERM (``kill PID``) finishes its step, writes ``last`` and exits 0: nothing lost, no
    DataLoader worker left behind."""
    import signal
    import time

    run = tmp_path / "term"
    cfg = tmp_path / "workers.yaml"
    cfg.write_text(f"base: {TINY}\nname: tiny-workers\ntrain:\n  num_workers: 1\n")  # as cpu-small's
    cmd = [sys.executable, "-m", "grip.cli", "train", "--config", str(cfg), "--bench", str(bench), "--out",
           str(run), "--epochs", "1000", "--threads", "1"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"), stderr=subprocess.PIPE,
                            stdout=subprocess.DEVNULL, text=True)  # fmt: skip
    try:
        deadline = time.time() + 240
        while time.time() < deadline and proc.poll() is None:
            log = run / "log.csv"
            if log.is_file() and len(log.read_text().splitlines()) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.stderr.read()[-2000:]
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-2000:]
    assert "SIGTERM: stopped after step" in err
    card = json.loads((run / "last.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["terminated"] is True and card["step"] == summary["steps"] >= 1
    time.sleep(1.0)
    left = []  # processes still running with this run's folder on their command line (its data worker)
    for proc_dir in Path("/proc").glob("[0-9]*"):
        try:
            if str(run).encode() in (proc_dir / "cmdline").read_bytes():
                left.append(proc_dir.name)
        except OSError:
            continue
    assert not left


def test_init_weights_partial():
    """--init-partial copies every tensor that fits and leaves the others at their initialisation; without it
    a misfit is a GripInputError naming the tensors."""
    from model.train import init_weights

    tiny = load_config(TINY)
    torch.manual_seed(0)
    src = Stage1Net(tiny).state_dict()
    torch.manual_seed(1)
    net = Stage1Net(tiny.replace(transformer=dataclasses.replace(tiny.transformer, d_model=48)))
    fresh = {k: v.clone() for k, v in net.state_dict().items()}
    with pytest.raises(GripInputError, match="--init-partial"):
        init_weights(net, src, "src.safetensors", partial=False)
    kept, skipped = init_weights(net, src, "src.safetensors", partial=True)
    own = net.state_dict()
    assert "img_in.weight" in skipped and torch.equal(own["img_in.weight"], fresh["img_in.weight"])
    backbone = [k for k in kept if k.startswith("image_backbone.")]
    assert backbone and all(torch.equal(own[k], src[k]) for k in backbone)
    assert set(kept) | set(skipped) == set(src)
    # --init-skip: the same config, the coarse path reset (what a reshaped transformer resets)
    net = Stage1Net(tiny)
    fresh = {k: v.clone() for k, v in net.state_dict().items()}
    kept, skipped = init_weights(net, src, "src", partial=False, skip=("transformer.", "img_in"))
    own = net.state_dict()
    assert skipped and all(k.startswith(("transformer.", "img_in")) for k in skipped)
    assert all(torch.equal(own[k], fresh[k]) for k in skipped)
    assert all(torch.equal(own[k], src[k]) for k in kept)
    with pytest.raises(GripInputError, match="no tensor of the checkpoint starts with"):
        init_weights(net, src, "src", partial=False, skip=("transformers.",))


def test_lr_schedules():
    from model.config import TrainConfig
    from model.train import lr_at

    exp = TrainConfig(lr=1e-4, lr_decay=0.5)
    assert lr_at(exp, 123, 2, 1000) == pytest.approx(2.5e-5)
    cos = TrainConfig(lr=1e-4, schedule="cosine", warmup_steps=10, min_lr_ratio=0.1)
    assert lr_at(cos, 0, 0, 110) == pytest.approx(1e-5)  # warm-up: linear from lr / warmup_steps
    assert lr_at(cos, 9, 0, 110) == pytest.approx(1e-4)
    assert lr_at(cos, 10, 0, 110) == pytest.approx(1e-4)  # the cosine starts at lr ...
    assert lr_at(cos, 60, 3, 110) == pytest.approx(0.5 * (1e-4 + 1e-5))  # ... is halfway at mid-run ...
    assert lr_at(cos, 110, 9, 110) == pytest.approx(1e-5)  # ... ends at the floor and stays there
    assert lr_at(cos, 500, 40, 110) == pytest.approx(1e-5)
    # the last third of a run still learns: above 2.5x the floor at two thirds of the way
    assert lr_at(cos, 76, 5, 110) > 2.5e-5
    with pytest.raises(GripInputError, match="schedule"):
        TrainConfig(schedule="linear")


def test_an_empty_val_split_skips_validation_instead_of_failing_after_training(cfg, tmp_path):
    """A benchmark whose val split lists no pairs trains without validation (it used to fail at the first
    validation, after the training steps, with "no pairs to aggregate")."""
    from grip.data.toy import write_toy_bench
    from model.train import load_val_set

    bench = write_toy_bench(tmp_path / "bench", {"train": 1, "val": 0}, 64, 80)
    assert load_val_set(bench, cfg) is None
    full = write_toy_bench(tmp_path / "full", {"train": 1, "val": 1}, 64, 80)
    assert len(load_val_set(full, cfg)) == 1


def test_validation_can_draw_from_another_benchmarks_split(cfg, tmp_path):
    """train.val_bench / val_split: the periodic validation on held-out rooms (another benchmark's test
    split) instead of the training benchmark's val split."""
    from grip.data.toy import write_toy_bench
    from model.train import load_val_set

    bench = write_toy_bench(tmp_path / "bench", {"train": 1, "val": 1}, 64, 80)
    rooms = write_toy_bench(tmp_path / "rooms", {"train": 1, "val": 0, "test": 2}, 64, 80)
    held_out = cfg.replace(train=dataclasses.replace(cfg.train, val_bench=str(rooms), val_split="test"))
    val_set = load_val_set(bench, held_out)
    assert len(val_set) == 2 and val_set.bench == rooms
    no_val = cfg.replace(train=dataclasses.replace(cfg.train, val_bench=str(rooms)))  # its val split is empty
    assert load_val_set(bench, no_val) is None
    with pytest.raises(GripInputError, match="val_split"):
        TrainConfig(val_split="holdout")


class _Pairs(torch.utils.data.Dataset):
    """Four fixed 'pairs' (3-vectors) for the trainer-loop test."""

    xs = torch.tensor([[1.0, 0.0, 2.0], [0.5, -1.0, 0.0], [0.0, 2.0, 1.0], [-1.0, 1.0, 1.0]])

    def __len__(self) -> int:
        return len(self.xs)

    def __getitem__(self, i: int) -> torch.Tensor:
        return self.xs[i]

    def set_epoch(self, epoch: int) -> None:
        pass


def test_accumulate_steps_once_on_the_mean_gradient_of_its_pairs(cfg, tmp_path):
    """train.accumulate = 2: one Adam step on the mean loss of the two pairs the epoch order gives first; an
    epoch keeps its 4 pairs and so has 2 optimizer steps."""
    import copy

    from model.train import DistInfo, StageLoop, TrainState, epoch_order, run_training

    tc = dataclasses.replace(cfg.train, accumulate=2, epochs=1, steps_per_epoch=4, lr=0.1, grad_clip=0.0,
                             schedule="exponential", weight_decay=0.0, num_workers=0, save_every=0,
                             log_every=1)  # fmt: skip
    run_cfg = cfg.replace(train=tc)
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 1, bias=False)
    start = copy.deepcopy(net)

    def loss_of(model: torch.nn.Module, x: torch.Tensor, index: int) -> torch.Tensor:
        return ((model(x) - float(index)) ** 2).sum()

    def step(x, index, epoch):
        loss = loss_of(net, x, index)
        return {"loss": loss, "coarse": loss, "fine": loss}, {}

    def make_stage():
        opt = torch.optim.Adam(net.parameters(), lr=tc.lr, weight_decay=0.0)
        return StageLoop(card={"stage": 1}, net=net, optimizer=opt, step=step, log_fields=LOG_FIELDS,
                         validate=None, better=lambda new, best: True, parameters=3)  # fmt: skip

    for name in ("one", "all"):
        (tmp_path / name).mkdir()
    state = TrainState()
    run_training(
        make_stage(), run_cfg, tmp_path / "one", _Pairs(), state, resume=False, max_steps=1, quiet=True
    )
    assert state.step == 1 and state.epoch_step == 1
    first = epoch_order(4, 4, tc.seed, 0, 0, DistInfo())[:2].tolist()
    ref_opt = torch.optim.Adam(start.parameters(), lr=tc.lr, weight_decay=0.0)
    (
        (loss_of(start, _Pairs.xs[first[0]], first[0]) + loss_of(start, _Pairs.xs[first[1]], first[1])) / 2
    ).backward()
    ref_opt.step()
    torch.testing.assert_close(net.weight, start.weight)
    full = TrainState()
    run_training(
        make_stage(), run_cfg, tmp_path / "all", _Pairs(), full, resume=False, max_steps=None, quiet=True
    )
    assert (full.step, full.epoch) == (2, 1)
    rows = (tmp_path / "all" / "log.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


def test_mix_appends_the_second_benchmarks_pairs_at_its_share(cfg, tmp_path):
    """train.mix_bench / mix_share: the second benchmark's train pairs make that share of the training pairs
    (repeated as needed), load as samples, and leave validation and evaluation alone."""
    from grip.data.toy import write_toy_bench
    from grip.errors import GripInputError
    from model.data import PairDataset

    main = write_toy_bench(tmp_path / "main", {"train": 3, "val": 1, "test": 1}, 128, 160)
    real = write_toy_bench(tmp_path / "real", {"train": 2, "val": 1, "test": 1}, 128, 160)
    mixed_cfg = cfg.replace(train=dataclasses.replace(cfg.train, mix_bench=str(real), mix_share=0.5))
    ds = PairDataset(main, "train", mixed_cfg, train=True)
    assert (len(ds), ds.mixed) == (6, 3)
    assert [p.image.parent.parent.name for p in ds.pairs[3:]] == ["real"] * 3
    sample = ds[4]
    assert sample.targets is not None and sample.image.shape[0] == 3
    assert len(PairDataset(main, "val", mixed_cfg, train=False)) == 1
    assert len(PairDataset(main, "train", mixed_cfg, train=False)) == 3  # evaluation: the split as it is
    with pytest.raises(GripInputError, match="mix_share"):
        dataclasses.replace(cfg.train, mix_share=0.2)  # no mix_bench
    # several benchmarks, all their splits pooled (new rooms), but only in the rooms each trains on: toy-b has
    # no training pairs in "rooms" (a test room), so none of its pairs enters; a share below the pool (3 of
    # 2 + 3) draws from both benchmarks, none twice
    rooms = write_toy_bench(tmp_path / "rooms", {"train": 1, "val": 2, "test": 2}, 128, 160)
    pooled = {"mix_bench": (str(real), str(rooms)), "mix_splits": ("train", "val", "test"), "mix_share": 0.5}
    pooled_cfg = cfg.replace(train=dataclasses.replace(cfg.train, **pooled))
    ds = PairDataset(main, "train", pooled_cfg, train=True)
    assert ds.mixed == 3 and len(set(ds.pairs[3:])) == 3
    assert {p.image.parent.parent.name for p in ds.pairs[3:]} == {"real", "rooms"}
    from model.data import mix_pool

    assert [(p.scene, p.image.name[:4]) for p in mix_pool(rooms, ("train", "val", "test"))] == [
        ("toy-a", "trai"), ("toy-a", "val-"), ("toy-a", "test")]  # fmt: skip
    for bad in ({"mix_splits": ("train", "dev")}, {"mix_splits": ()}, {"mix_bench": ()}):
        with pytest.raises(GripInputError, match="mix_"):
            dataclasses.replace(pooled_cfg.train, **bad)


def test_real_bench_adds_only_its_train_pairs_at_its_own_share(cfg, tmp_path):
    """train.real_bench / real_share: the real benchmark's train pairs (never its val / test frames) join at
    their own share beside mix_share's; the shares must leave the main benchmark some."""
    from grip.data.toy import write_toy_bench
    from grip.errors import GripInputError
    from model.data import PairDataset

    main = write_toy_bench(tmp_path / "main", {"train": 2, "val": 1, "test": 1}, 128, 160)
    rooms = write_toy_bench(tmp_path / "rooms", {"train": 2, "val": 2, "test": 2}, 128, 160)
    real = write_toy_bench(tmp_path / "real", {"train": 1, "val": 1, "test": 1}, 128, 160)
    shares = {"mix_bench": str(rooms), "mix_splits": ("train", "val", "test"), "mix_share": 0.6,
              "real_bench": (str(real),), "real_share": 0.2}  # fmt: skip
    ds = PairDataset(main, "train", cfg.replace(train=dataclasses.replace(cfg.train, **shares)), train=True)
    assert (len(ds), ds.mixed, ds.real) == (10, 6, 2)
    assert [p.image.parent.parent.name for p in ds.pairs] == ["main"] * 2 + ["rooms"] * 6 + ["real"] * 2
    assert {p.image.name[:4] for p in ds.pairs[-2:]} == {"trai"}  # the real val / test frames stay out
    assert {p.image.name[:4] for p in ds.pairs[2:8]} == {"trai", "val-", "test"}
    only_real = PairDataset(main, "train", cfg.replace(train=dataclasses.replace(
        cfg.train, real_bench=str(real), real_share=0.5)), train=True)  # fmt: skip
    assert (len(only_real), only_real.mixed, only_real.real) == (4, 0, 2)
    for bad in (
        {"real_share": 0.5},
        {"real_bench": (), "real_share": 0.1},
        {"real_bench": str(real), "real_share": 0.4, "mix_bench": str(rooms), "mix_share": 0.6},
    ):
        with pytest.raises(GripInputError, match="real_"):
            dataclasses.replace(cfg.train, **bad)


def test_pool_indices_cover_the_pool_once_before_repeating():
    from model.data import pool_indices

    assert pool_indices(4, 6) == [0, 1, 2, 3, 0, 1]
    assert pool_indices(10, 4) == [0, 2, 5, 7]
    assert sorted(set(pool_indices(9, 9))) == list(range(9))


def test_sweep_order_visits_every_pair_once_before_repeating_across_short_epochs():
    """train.epoch_sampling "sweep": epochs of 6 pairs over 20 visit all 20 once in the first 20 positions
    (then a new permutation), the two ranks share each epoch without overlap, a resumed epoch continues the
    same order; "permutation" (the old order) repeats pairs within the first 20 draws for this seed."""
    from model.train import DistInfo, epoch_order

    n, per_rank, world = 20, 3, 2
    stream = []
    for epoch in range(7):
        ranks = [epoch_order(n, per_rank, 5, epoch, 0, DistInfo(rank=r, world=world)) for r in range(world)]
        assert not set(ranks[0].tolist()) & set(ranks[1].tolist())
        resumed = epoch_order(n, per_rank, 5, epoch, 1, DistInfo(rank=1, world=world))
        assert np.array_equal(resumed, ranks[1][1:])
        merged = np.empty(per_rank * world, dtype=np.int64)
        for r in range(world):
            merged[r::world] = ranks[r]
        stream += merged.tolist()
    assert sorted(stream[:n]) == list(range(n)) and sorted(stream[n : 2 * n]) == list(range(n))
    assert stream[:n] != stream[n : 2 * n]
    old = [i for e in range(4) for i in epoch_order(n, 6, 5, e, 0, DistInfo(), "permutation").tolist()]
    assert len(set(old[:n])) < n
    with pytest.raises(GripInputError, match="epoch_sampling"):
        dataclasses.replace(load_config("configs/tiny.yaml").train, epoch_sampling="random")


def test_sample_coverage_counts_the_trainers_draws():
    """benchmarks/sample_coverage.py: 3 epochs of 2 ranks x 2 steps x 2 pairs over 20 pairs draw 24 pairs,
    the sweep all distinct up to the set's size (20), the old per-epoch permutation fewer for this seed."""
    from conftest import load_benchmark_script

    cov = load_benchmark_script("sample_coverage")
    assert cov.distinct_draws(20, 8, 2, 6, 2, 3, "sweep") == (24, 20)
    drawn, distinct = cov.distinct_draws(20, 8, 2, 5, 2, 3, "sweep")
    assert (drawn, distinct) == (20, 20)
    assert cov.distinct_draws(20, 8, 2, 5, 2, 3, "permutation")[1] < 20


def test_a_resumed_run_drops_the_log_rows_and_validations_after_its_checkpoint(tmp_path):
    """Resumed from step 2, a run replays steps 3-4: their old log.csv rows and val.jsonl lines go."""
    path = tmp_path / "log.csv"
    log = CsvLog(path, ["step", "loss"], append=False)
    for step in range(1, 5):
        log.write({"step": step, "loss": 1.0 / step})
    log.close()
    log = CsvLog(path, ["step", "loss", "new_field"], append=True, after_step=2)
    log.write({"step": 3, "loss": 0.5})
    log.close()
    lines = path.read_text().splitlines()
    assert lines[0] == "step,loss"  # the file's own columns are kept
    assert [ln.split(",")[0] for ln in lines[1:]] == ["1", "2", "3"]
    assert lines[3] == "3,0.5"
    val = tmp_path / "val.jsonl"
    val.write_text("".join(json.dumps({"step": k, "IR": k / 10}) + "\n" for k in (2, 4)))
    drop_jsonl_after(val, 3)
    assert [json.loads(ln)["step"] for ln in val.read_text().splitlines()] == [2]
