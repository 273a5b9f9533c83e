"""The accuracy benchmark's bookkeeping on constructed points with known errors (no renders): matching
to truth, sigma / bias / RMS, the common subset of two methods, pooling over seeds and the verdict."""

from __future__ import annotations

import numpy as np
import pytest

from bench import accuracy_extract as bench
from cellctl.perception.scoring import bias_mm, common_crossings, rms_mm, score, sigma_mm

PITCH_M = 0.05
EXACT = dict(rel=1e-9, abs=1e-9)  # the figures are exact; only float rounding of mm sums is allowed for


def lattice(columns: int = 10, rows: int = 4, depth_m: float = 1.0) -> np.ndarray:
    """(columns * rows, 3) true crossings in the camera frame, PITCH_M apart, depth_m in front."""
    u, v = np.meshgrid(np.arange(columns), np.arange(rows))
    return np.column_stack([PITCH_M * u.ravel(), PITCH_M * v.ravel(), np.full(u.size, depth_m)])


def alternating(n: int, spread_m: float, bias_m: float = 0.0) -> np.ndarray:
    """n (even) Z errors +spread, -spread, ... plus bias: mean = bias, RMS = hypot(spread, bias),
    sigma (n - 1 divisor) = spread * sqrt(n / (n - 1))."""
    assert n % 2 == 0
    z = bias_m + spread_m * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return np.column_stack([np.zeros(n), np.zeros(n), z])


def method_points(truth: np.ndarray, crossings, errors_m: np.ndarray, false_points: int = 0) -> np.ndarray:
    """Points at the given crossings with the given errors, plus false ones half a pitch off the lattice."""
    points = truth[np.asarray(crossings, int)] + errors_m
    strays = truth[:false_points] + np.array([0.5 * PITCH_M, 0.5 * PITCH_M, 0.0])
    return np.concatenate([points, strays])


def test_score_counts_and_errors_on_constructed_points():
    truth = lattice()
    visible = np.ones(len(truth), bool)
    visible[39] = False  # hidden, yet matched below: an error, not a found crossing
    matched = [0, 1, 2, 3, 39]
    errors = np.array([[1e-3, 0, 0], [0, -2e-3, 0], [0, 0, 3e-3], [1e-3, 1e-3, 1e-3], [0, 0, -1e-3]])
    duplicate = truth[2] + [0, 0, 0.010]  # a second, worse point for crossing 2: false
    far_off = truth[5] + [0.5 * PITCH_M, 0, 0]  # 25 mm off: beyond the 0.4-pitch tolerance (20 mm), false
    points = np.concatenate([truth[matched] + errors, [duplicate, far_off]])
    result = score(points, truth, visible)
    assert (result.found, result.visible, result.extracted, result.false) == (4, 39, 7, 2)
    assert sorted(result.crossings.tolist()) == matched
    np.testing.assert_allclose(result.errors_at(matched), errors, atol=1e-12)
    assert result.rms_mm == pytest.approx(1000 * np.sqrt((errors**2).mean(axis=0)), **EXACT)
    with pytest.raises(ValueError, match="not matched"):
        result.errors_at([4])


def test_sigma_bias_rms_of_known_errors():
    n, spread, bias = 10, 0.001, 0.0005
    errors = alternating(n, spread, bias)
    assert sigma_mm(errors)[2] == pytest.approx(1000 * spread * np.sqrt(n / (n - 1)), **EXACT)
    assert bias_mm(errors)[2] == pytest.approx(1000 * bias, **EXACT)
    assert rms_mm(errors)[2] == pytest.approx(1000 * np.hypot(spread, bias), **EXACT)
    assert sigma_mm(errors)[:2] == pytest.approx([0, 0], abs=1e-12)
    assert np.all(np.isnan(sigma_mm(errors[:1]))) and np.all(np.isnan(rms_mm(errors[:0])))


def test_common_subset_judges_the_same_crossings():
    """The paper's method finds only the easy crossings 0-9 (Z +-0.5 mm); robust finds all 20, +-0.3 mm
    on the easy ones and +-3 mm on the hard ones: robust's own sigma is worse, yet on the common subset
    it is better, and the verdict says so."""
    truth = lattice(10, 2)
    easy, hard = np.arange(10), np.arange(10, 20)
    paper = score(method_points(truth, easy, alternating(10, 0.0005)), truth)
    robust_errors = np.concatenate([alternating(10, 0.0003), alternating(10, 0.003)])
    robust = score(method_points(truth, np.concatenate([easy, hard]), robust_errors), truth)
    assert robust.sigma_mm[2] > paper.sigma_mm[2]  # the misleading own-subset comparison
    assert common_crossings(paper, robust).tolist() == easy.tolist()

    rows = [bench.score_row(0.4, 50, "paper", paper, 10), bench.score_row(0.4, 50, "robust", robust, 20)]
    bench.add_common(rows)
    for row in rows:
        assert row["common_n"] == 10
    paper_row, robust_row = rows
    assert paper_row["common_rms_mm"][2] == pytest.approx(0.5, **EXACT)
    assert robust_row["common_rms_mm"][2] == pytest.approx(0.3, **EXACT)
    assert robust_row["common_sigma_mm"][2] == pytest.approx(0.3 * np.sqrt(10 / 9), **EXACT)
    pooled = [bench.pool([row]) for row in rows]
    error = {c.name: c for c in bench.beats_checks(pooled)}["error (common-subset RMS no higher on any axis)"]
    assert error.met and error.failing == []


def test_pool_over_seeds_means_counts_and_pools_errors():
    """Seed 1: crossings 0-9 with Z +-1 mm; seed 2: 0-9 with Z 2 +-1 mm and one false point. Pooled Z
    errors: five each of +1, -1, +3, +1 mm: mean 1, RMS sqrt(3), sigma sqrt(40 / 19)."""
    truth = lattice(10, 2)
    first = score(method_points(truth, range(10), alternating(10, 0.001)), truth)
    second = score(method_points(truth, range(10), alternating(10, 0.001, 0.002), false_points=1), truth)
    seeds = [bench.score_row(0.6, 10, "robust", first, 10, 5.0), bench.score_row(0.6, 10, "robust", second, 9, 7.0)]
    for row in seeds:
        bench.add_common([row])  # no paper row: an empty common subset
    pooled = bench.pool(seeds)
    assert pooled["seeds"] == 2
    assert (pooled["found"], pooled["visible"], pooled["false"], pooled["extracted"]) == (10, 20, 0.5, 10.5)
    assert (pooled["detected"], pooled["ms"], pooled["common_n"]) == (9.5, 6.0, 0)
    assert pooled["bias_mm"][2] == pytest.approx(1.0, **EXACT)
    assert pooled["rms_mm"][2] == pytest.approx(np.sqrt(3.0), **EXACT)
    assert pooled["sigma_mm"][2] == pytest.approx(np.sqrt(40 / 19), **EXACT)
    assert np.all(np.isnan(pooled["common_rms_mm"]))
    with pytest.raises(ValueError, match="different views"):
        bench.pool([seeds[0], bench.score_row(0.8, 10, "robust", first, 10)])


def view_rows(distance_m, angle_deg, robust_found, robust_false, robust_spread_m, paper_found, paper_false, hidden=0):
    """Both methods on one constructed 10 x 4 view (40 crossings, the last `hidden` not visible): each
    finds the first `found` crossings, robust with Z +-robust_spread_m, the paper's with Z +-1.5 mm,
    plus false points."""
    truth = lattice()
    visible = np.arange(len(truth)) < len(truth) - hidden
    rows = []
    for method, found, false, spread in (
        ("paper", paper_found, paper_false, 0.0015),
        ("robust", robust_found, robust_false, robust_spread_m),
    ):
        points = method_points(truth, range(found), alternating(found, spread), false)
        rows.append(bench.score_row(distance_m, angle_deg, method, score(points, truth, visible), found))
    bench.add_common(rows)
    return [bench.pool([row]) for row in rows]


def test_verdict_names_exactly_the_failing_views():
    rows = [
        *view_rows(0.4, 0, 40, 0, 0.0005, 40, 3),  # all targets met, beats the paper
        *view_rows(1.0, 30, 38, 0, 0.0025, 20, 0, hidden=1),  # misses 1 of 39; sigma 2.5 * sqrt(38/37) mm > 2
        *view_rows(1.4, 0, 36, 0, 0.0010, 16, 0),  # 90.0 % at 1.4 m: just met
        *view_rows(1.4, 50, 34, 1, 0.0020, 36, 0),  # 85 % (fails), 1 false in 35 (fails), fewer found, Z worse
    ]
    sigma, rms, *others = bench.target_checks(rows)
    assert sigma.name == "<= 2 mm per axis up to 1 m (sigma, as Fig. 10)"
    assert not sigma.met and sigma.failing == [f"1.0 m 30 deg (Z {2.5 * np.sqrt(38 / 37):.2f} mm)"]
    assert rms.name == "<= 2 mm per axis up to 1 m (RMS, bias included)"
    assert not rms.met and rms.failing == ["1.0 m 30 deg (Z 2.50 mm)"]  # no bias: RMS = spread exactly
    checks = {c.name.split(" (")[0]: c for c in others}
    assert checks["every visible crossing found up to 1 m"].failing == ["1.0 m 30 deg (38/39)"]
    far = checks[">= 90 % found at 1.4 m"]
    assert not far.met and far.failing == ["1.4 m 50 deg (85.0 %)"]
    assert far.detail == f"{100 * 70 / 80:.1f} % pooled over 2 views"
    assert checks["<= 1 % false"].failing == ["1.4 m 50 deg (1/35 = 2.9 %)"]

    beats = {c.name.split(" (")[0]: c for c in bench.beats_checks(rows)}
    assert beats["found"].failing == ["1.4 m 50 deg (34 vs 36)"]
    assert beats["false"].failing == ["1.4 m 50 deg (1 vs 0)"]
    # robust's Z RMS on the common crossings: 0.5, 2.5, 1.0, 2.0 mm against the paper's 1.5 mm
    error = beats["error"]
    assert error.failing == [
        "1.0 m 30 deg (Z 2.50 vs 1.50 mm; 20 common)",
        "1.4 m 50 deg (Z 2.00 vs 1.50 mm; 34 common)",
    ]
    assert error.detail == "2/4 views"

    text = bench.verdict(rows)
    assert text.count("NOT MET") == 8  # sigma, RMS, found near, found far, false; found, false, error
    line = "- >= 90 % found at 1.4 m (per view): NOT MET (87.5 % pooled over 2 views); failing: 1.4 m 50 deg (85.0 %)"
    assert line in text.splitlines()


def test_views_without_a_common_crossing_are_not_compared():
    rows = [*view_rows(0.4, 0, 40, 0, 0.0005, 0, 5), *view_rows(0.6, 0, 40, 0, 0.0005, 40, 0)]
    error = {c.name.split(" (")[0]: c for c in bench.beats_checks(rows)}["error"]
    assert error.met and error.detail == "1/1 views; no common crossing, not compared: 0.4 m 0 deg"
