"""Stage 1's guided passes (ours, ``matching.guided``): after stage 1's PnP the same features are matched
again near where its pose projects the cloud, once per (C, F) window, and the better-supported pose is kept
(grip.runtime.pipeline.guided_passes). Torch-free: the parser, the manifest round trip, and the pipeline on
the toy pair with the shipped bundle."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from grip.errors import GripInputError
from grip.pnp import pose_inliers
from grip.runtime import pipeline
from grip.runtime.matching import MatchingConfig, format_guided, parse_guided
from grip.runtime.spec import Acceptance, spec_from_json, spec_to_json


@pytest.mark.parametrize(
    ("value", "want"),
    [
        ("64:32/32:16", ((64.0, 32.0), (32.0, 16.0))),
        ("none:32", ((None, 32.0),)),
        (" 128:None ", ((128.0, None),)),
        ("off", ()),
        ("", ()),
        ([[64, 32], [None, 16]], ((64.0, 32.0), (None, 16.0))),
        ((), ()),
    ],
)
def test_parse_guided_forms(value, want):
    assert parse_guided(value) == want
    assert parse_guided(format_guided(want)) == want  # the text form round-trips
    assert MatchingConfig(guided=value).guided == want  # the config normalises every form


@pytest.mark.parametrize("value", ["64", "64:32:16", "a:b", "0:16", "-4:8", "none:none", "inf:8", [[1, 2, 3]],
                                   [5], 7])  # fmt: skip
def test_parse_guided_rejects_bad_values_by_name(value):
    with pytest.raises(GripInputError) as err:
        MatchingConfig(guided=value)
    assert "matching.guided" in str(err.value)


def test_format_guided():
    assert format_guided(((64.0, 32.0), (None, 16.5))) == "64:32/none:16.5"
    assert format_guided(()) == "off"


def test_manifest_writes_guided_only_when_set():
    from grip.runtime.bundle import DEFAULT_BUNDLE

    shipped = json.loads((DEFAULT_BUNDLE / "manifest.json").read_text())["inference"]
    spec = spec_from_json(shipped)
    if "guided" not in shipped["matching"]:
        assert spec_to_json(spec) == shipped  # a manifest without passes is written unchanged
    on = dataclasses.replace(spec, matching=dataclasses.replace(spec.matching, guided="none:32/32:16"))
    data = json.loads(json.dumps(spec_to_json(on)))
    assert data["matching"]["guided"] == [[None, 32.0], [32.0, 16.0]]
    assert spec_from_json(data).matching.guided == ((None, 32.0), (32.0, 16.0))
    off = dataclasses.replace(spec, matching=dataclasses.replace(spec.matching, guided=()))
    assert "guided" not in spec_to_json(off)["matching"]


def test_acceptance_judges_the_unguided_support():
    res = pipeline.StageResult(np.zeros((100, 2)), np.zeros((100, 3)), np.ones(100, np.float32), np.eye(4),
                               100, None, np.ones(100, bool))  # fmt: skip
    rule = Acceptance(min_inliers=30, min_inlier_ratio=0.2)
    assert pipeline.accept(res, rule) == (True, None)
    ok, reason = pipeline.accept(dataclasses.replace(res, support=(12, 300)), rule)
    assert not ok and "12 inliers of 300" in reason
    assert pipeline.accept(dataclasses.replace(res, support=(90, 300)), rule) == (True, None)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    from grip.data.toy import toy_pair
    from grip.runtime import preprocess
    from grip.runtime.bundle import DEFAULT_BUNDLE
    from grip.runtime.engine import FEATURES, Registrar

    rgb, _, cloud, K, T = toy_pair(240, 320, seed=2)
    registrar = Registrar(DEFAULT_BUNDLE, intra_op_threads=1)
    prep = preprocess.prepare(rgb, cloud, K, registrar.spec)
    feats = registrar.stage1_features(prep)
    return registrar, prep, tuple(feats[k] for k in FEATURES), T


def _with_guided(spec, guided):
    """``spec`` with these passes from one start (the shipped bundle may have more: _with_starts)."""
    matching = dataclasses.replace(spec.matching, guided=guided, guided_starts=1)
    return dataclasses.replace(spec, matching=matching)


def test_one_pass_matches_inside_the_window_of_stage_1s_pose(toy):
    registrar, prep, feats, _ = toy
    spec = _with_guided(registrar.spec, ())
    first = pipeline.match_and_solve(feats, prep, spec)
    assert first.T_camera_from_cloud is not None and first.support is None
    guided_spec = _with_guided(spec, "48:12")
    res = pipeline.match_and_solve(feats, prep, guided_spec)
    T1 = first.T_camera_from_cloud
    window = pipeline.prior_window(T1, prep, guided_spec, (48.0, 12.0))
    uv = pipeline.project_at(T1, res.points, prep.K)
    assert res.num_correspondences > 0
    assert np.all(np.linalg.norm(uv - res.pixels, axis=1) <= window.radius_f + 1e-9)
    ci, cp = res.matches.coarse_img, res.matches.coarse_pcd
    assert np.all(np.linalg.norm(window.patch_uv[ci] - window.node_uv[cp], axis=1) <= window.radius_c + 1e-9)
    # the unguided matches stray from that pose: the pass made the difference
    far = np.linalg.norm(pipeline.project_at(T1, first.points, prep.K) - first.pixels, axis=1)
    assert (far > window.radius_f).any()
    # the kept pose has at least the support of stage 1's pose on the new matches, and `support` is its
    # support on the unguided ones
    threshold = pipeline.pose_threshold(spec.pose, prep.image_hw[1])
    T = res.T_camera_from_cloud
    assert int(pose_inliers(T, res.points, res.pixels, prep.K, threshold).sum()) == res.num_inliers
    assert int(pose_inliers(T1, res.points, res.pixels, prep.K, threshold).sum()) <= res.num_inliers
    n = int(pose_inliers(T, first.points, first.pixels, prep.K, threshold).sum())
    assert res.support == (n, first.num_correspondences)
    # the passes' time is counted on top of the result they start from (not against `first`'s own run: a
    # separate timing of the unguided matching, which may be slower than res's)
    assert pipeline.guided_passes(first, feats, prep, guided_spec).match_ms > first.match_ms


def _wrong_start(toy):
    """(spec with passes none:32/32:16 from one start, stage 1's unguided result, that result moved to a pose
    10 deg about the cloud centre and 40 cm from the truth)."""
    registrar, prep, feats, T_true = toy
    spec = _with_guided(registrar.spec, "none:32/32:16")
    first = pipeline.match_and_solve(feats, prep, _with_guided(spec, ()))
    centre = prep.pyramid.points[0].mean(axis=0)
    T_wrong = pipeline.perturbed_pose(T_true, centre, np.random.default_rng(0), 10.0, 0.4, exact=True)
    return spec, first, dataclasses.replace(first, T_camera_from_cloud=T_wrong)


def test_windowed_matches_support_any_pose_so_acceptance_does_not_count_them(toy):
    """Guided passes started from a pose far from the truth (10 deg about the cloud centre and 40 cm): nearly
    every match found near it is an inlier of it, yet few of the unguided matches are, and the acceptance rule
    judges those."""
    _, prep, feats, _ = toy
    spec, first, start = _wrong_start(toy)
    res = pipeline.guided_passes(start, feats, prep, spec)
    assert res.num_correspondences > 0 and res.inlier_ratio > 0.5
    n, total = res.support
    assert total == first.num_correspondences and n / total < spec.acceptance.min_inlier_ratio
    assert not pipeline.accept(res, spec.acceptance)[0]


def _with_starts(spec, k, screen=0):
    matching = dataclasses.replace(spec.matching, guided_starts=k, guided_screen=screen)
    return dataclasses.replace(spec, matching=matching)


def test_guided_starts_is_checked_and_written_only_when_set():
    for bad in (0, 9, 1.5, True, "2"):
        with pytest.raises(GripInputError, match="guided_starts"):
            MatchingConfig(guided_starts=bad)
    from grip.runtime.bundle import DEFAULT_BUNDLE

    spec = spec_from_json(json.loads((DEFAULT_BUNDLE / "manifest.json").read_text())["inference"])
    assert "guided_starts" not in spec_to_json(_with_starts(spec, 1))["matching"]
    data = json.loads(json.dumps(spec_to_json(_with_starts(spec, 3))))
    assert data["matching"]["guided_starts"] == 3 and spec_from_json(data).matching.guided_starts == 3


def test_guided_search_reports_the_start_with_the_most_unguided_support(toy, monkeypatch):
    """Two starts, a pose 10 deg / 40 cm from the truth first and the truth second: the passes from the second
    have more support on the unguided matches, so they are reported although the first start comes first;
    with one start the search is guided_passes from stage 1's pose alone."""
    _, prep, feats, T_true = toy
    spec, first, wrong = _wrong_start(toy)
    from_wrong = pipeline.guided_passes(wrong, feats, prep, spec)
    true = dataclasses.replace(first, T_camera_from_cloud=T_true)
    from_true = pipeline.guided_passes(true, feats, prep, spec)
    assert from_true.support[0] > from_wrong.support[0]
    calls = []

    def modes(result, prep_, spec_, k, method, *, seed=0):
        calls.append(k)
        return [result.T_camera_from_cloud, T_true], 1.5

    runs = []
    passes = pipeline.guided_passes

    def spy(*args, **kwargs):
        runs.append(passes(*args, **kwargs))
        return runs[-1]

    monkeypatch.setattr(pipeline, "stage1_hypotheses", modes)
    monkeypatch.setattr(pipeline, "guided_passes", spy)
    alone = pipeline.guided_search(wrong, feats, prep, spec)
    assert calls == [] and alone.support == from_wrong.support
    runs.clear()
    res = pipeline.guided_search(wrong, feats, prep, _with_starts(spec, 2))
    assert calls == [2] and len(runs) == 2
    assert res.support == from_true.support
    np.testing.assert_allclose(res.T_camera_from_cloud, from_true.T_camera_from_cloud)
    # both runs' time is counted, not only the winner's, and the modes' 1.5 ms
    assert res.match_ms == pytest.approx(first.match_ms + sum(r.match_ms - first.match_ms for r in runs))
    assert res.pose_ms == pytest.approx(first.pose_ms + 1.5 + sum(r.pose_ms - first.pose_ms for r in runs))


def test_passes_run_in_two_parts_are_the_passes(toy):
    """The first pass, then the rest from its result with the same unguided matches: the same pose, matches
    and support as all passes at once (what lets the screen continue a start instead of rerunning it)."""
    _, prep, feats, _ = toy
    spec, first, wrong = _wrong_start(toy)
    passes = spec.matching.guided
    assert len(passes) == 2
    whole = pipeline.guided_passes(wrong, feats, prep, spec)
    head = pipeline.guided_passes(wrong, feats, prep, spec, passes=passes[:1])
    tail = pipeline.guided_passes(head, feats, prep, spec, passes=passes[1:], unguided=wrong)
    np.testing.assert_array_equal(tail.T_camera_from_cloud, whole.T_camera_from_cloud)
    np.testing.assert_array_equal(tail.points, whole.points)
    assert tail.support == whole.support and tail.num_inliers == whole.num_inliers
    assert head.support[1] == tail.support[1] == first.num_correspondences
    # without `unguided` the tail would count support on the first pass's guided matches instead
    alone = pipeline.guided_passes(head, feats, prep, spec, passes=passes[1:])
    assert alone.support[1] == head.num_correspondences != first.num_correspondences


def test_screened_search_runs_the_rest_from_the_best_start_only(toy, monkeypatch):
    """guided_screen 1 with two passes and two starts (10 deg / 40 cm off, then the truth): each start runs
    one pass, the truth's has more unguided support and alone runs the second; the result is the truth's full
    run, and the time counts both screening passes and the continuation."""
    _, prep, feats, T_true = toy
    spec, first, wrong = _wrong_start(toy)
    true = dataclasses.replace(first, T_camera_from_cloud=T_true)
    from_true = pipeline.guided_passes(true, feats, prep, spec)
    monkeypatch.setattr(
        pipeline, "stage1_hypotheses", lambda r, p, s, k, m, *, seed=0: ([r.T_camera_from_cloud, T_true], 0.0)
    )
    calls = []
    passes = pipeline.guided_passes

    def spy(start, *args, **kwargs):
        calls.append((start, kwargs.get("passes"), passes(start, *args, **kwargs)))
        return calls[-1][2]

    monkeypatch.setattr(pipeline, "guided_passes", spy)
    res = pipeline.guided_search(wrong, feats, prep, _with_starts(spec, 2, 1))
    assert [len(c[1]) for c in calls] == [1, 1, 1]
    (_, _, screen_wrong), (_, _, screen_true), (cont_in, _, cont_out) = calls
    assert screen_true.support[0] > screen_wrong.support[0]
    np.testing.assert_array_equal(cont_in.T_camera_from_cloud, screen_true.T_camera_from_cloud)
    np.testing.assert_allclose(res.T_camera_from_cloud, from_true.T_camera_from_cloud)
    assert res.support == from_true.support
    spent = (
        first.match_ms + (screen_wrong.match_ms - first.match_ms) + (screen_true.match_ms - first.match_ms)
    )
    assert cont_in.match_ms == pytest.approx(spent) and res.match_ms > spent
    # a screen as deep as the passes is no screen: two full runs, no continuation
    calls.clear()
    full = pipeline.guided_search(wrong, feats, prep, _with_starts(spec, 2, 2))
    assert [len(c[1]) for c in calls] == [2, 2] and full.support == from_true.support


def test_a_pass_repeating_a_fixed_point_is_skipped_with_the_same_result(toy, monkeypatch):
    registrar, prep, feats, _ = toy
    spec = _with_guided(registrar.spec, ())
    first = pipeline.match_and_solve(feats, prep, spec)
    radii = (48.0, 12.0)
    # one pass at a time never skips: the chain of six single passes, and which of them kept the pose
    chain, kept, current = [], [], first
    for _ in range(6):
        nxt = pipeline.guided_passes(current, feats, prep, spec, passes=(radii,), unguided=first)
        kept.append(np.array_equal(nxt.T_camera_from_cloud, current.T_camera_from_cloud))
        chain.append(nxt)
        current = nxt
    assert any(kept[:-1]), "the toy pair should reach a fixed point within six passes"
    calls = []
    solve = pipeline._match_solve
    monkeypatch.setattr(pipeline, "_match_solve", lambda *a, **k: calls.append(1) or solve(*a, **k))
    res = pipeline.guided_passes(first, feats, prep, spec, passes=(radii,) * 6, unguided=first)
    np.testing.assert_array_equal(res.T_camera_from_cloud, chain[-1].T_camera_from_cloud)
    np.testing.assert_array_equal(res.pixels, chain[-1].pixels)
    assert res.support == chain[-1].support and res.num_inliers == chain[-1].num_inliers
    assert len(calls) == kept.index(True) + 1  # the passes after the first that kept the pose did not run
    calls.clear()  # another window after a fixed point runs
    pipeline.guided_passes(first, feats, prep, spec, passes=(radii,) * 6 + ((64.0, 32.0),), unguided=first)
    assert len(calls) == kept.index(True) + 2


def test_guided_screen_is_checked_and_written_only_when_set():
    for bad in (-1, 1.5, True, "1"):
        with pytest.raises(GripInputError, match="guided_screen"):
            MatchingConfig(guided_screen=bad)
    from grip.runtime.bundle import DEFAULT_BUNDLE

    spec = spec_from_json(json.loads((DEFAULT_BUNDLE / "manifest.json").read_text())["inference"])
    assert "guided_screen" not in spec_to_json(_with_starts(spec, 3, 0))["matching"]
    data = json.loads(json.dumps(spec_to_json(_with_starts(spec, 3, 2))))
    assert data["matching"]["guided_screen"] == 2 and spec_from_json(data).matching.guided_screen == 2


def test_more_starts_never_report_less_unguided_support(toy):
    registrar, prep, feats, _ = toy
    spec = _with_guided(registrar.spec, "none:32/32:16")
    one = pipeline.match_and_solve(feats, prep, spec)
    three = pipeline.match_and_solve(feats, prep, _with_starts(spec, 3))
    assert three.support[0] >= one.support[0] and three.support[1] == one.support[1]


def test_the_engine_runs_the_passes_of_its_spec(toy):
    from grip.runtime.engine import Registrar

    registrar, prep, _, _ = toy
    r = Registrar(registrar.bundle.path, intra_op_threads=1)
    r.replace_matching_settings(guided=parse_guided("none:32"))
    reg = r.register_prepared(prep)
    assert r.spec.matching.guided == ((None, 32.0),)
    assert reg.final.support is not None
    assert reg.success == pipeline.accept(reg.final, r.spec.acceptance)[0]
    r.replace_matching_settings(guided=())
    assert r.register_prepared(prep).final.support is None


def test_grip_eval_takes_guided_and_records_it(bench, tmp_path, capsys):
    from grip.cli import main
    from grip.runtime.bundle import DEFAULT_BUNDLE

    out = tmp_path / "eval.json"
    args = ["eval", "--bundle", str(DEFAULT_BUNDLE), "--bench", str(bench), "--split", "test", "--limit", "1",
            "--threads", "1", "--guided", "none:32/32:16", "--guided-starts", "2", "--guided-screen", "1",
            "--json", str(out)]  # fmt: skip
    assert main(args) == 0
    config = json.loads(out.read_text())["config"]
    assert (
        config["guided"] == "none:32/32:16" and config["guided_starts"] == 2 and config["guided_screen"] == 1
    )
    capsys.readouterr()
    rc = main(["eval", "--bundle", str(DEFAULT_BUNDLE), "--bench", str(bench), "--split", "test",
               "--limit", "1", "--guided-starts", "0"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc != 0 and "--guided-starts" in err and "Traceback" not in err
    capsys.readouterr()
    rc = main(["eval", "--bundle", str(DEFAULT_BUNDLE), "--bench", str(bench), "--split", "test",
               "--limit", "1", "--guided", "32"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc != 0 and "--guided" in err and "Traceback" not in err
    capsys.readouterr()
    rc = main(["eval", "--bundle", str(DEFAULT_BUNDLE), "--bench", str(bench), "--split", "test",
               "--limit", "1", "--guided-screen", "-1"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc != 0 and "--guided-screen" in err and "Traceback" not in err
