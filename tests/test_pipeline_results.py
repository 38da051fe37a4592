"""Properties of the pipeline's results that hold whatever the numbers are.

The checks read the ``summary.json`` files of a finished pipeline in the folder
``$HEMOLIB_RESULTS`` (``make test`` runs them on ``results/quick`` after the quick
pipeline) and are skipped when the variable is unset: every field present and
finite where it must be, intervals containing their MLE, classes matching their
closed ends, indices and variance ratios where they must lie, test errors below
a bound, and notebook 05's emulator intervals those of notebooks 03 and 04.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from hemolib import parameter_space
from hemolib.emulator import ALL_OUTPUTS, DEFAULT_OUTPUTS
from hemolib.identifiability import CLASSES, DESIGNS, RANGES, study_report

MODELS = ("windkessel", "structured-tree")
PROFILES = {"windkessel": "03_windkessel_profiles", "structured-tree": "04_structured_tree_profiles"}
"""The notebook holding each model's profiles."""

MSRE_MEDIAN_BOUND = 1e-2
"""Median test MSRE of every emulator: below 1e-2 (a typical error under 10 % of the series'
maximum) even in quick mode, whose largest median is 3.6e-3 (structured-tree P1)."""

TOLERANCE = 1e-12
"""Rounding allowance of exact relations (indices, ratios, interval ends)."""

ROW_FIELDS = {"dataset", "subset", "design", "param", "mle", "truth", "ci", "class", "open",
              "disjoint", "range", "profile_range", "rank", "max_rank", "fixed_at", "quality",
              "local"}
QUALITY_FIELDS = {"points", "failed", "repaired", "at_bound", "outside_training", "jumps",
                  "check", "mle_replaced"}
ROW_LISTS = ("results", "global_emulators", "study_setting", "study_window")
"""The summary rows of notebooks 03 and 04: main result, global emulators, the study's setting
over the bounds and in its window."""

CHECK_FIELDS = {"emulator_ci", "simulator_ci", "emulator_class", "simulator_class", "agree",
                "max_abs_diff_dnll", "global_ci", "global_class"}
CONFIRMED_FIELDS = {"confirmed_ci", "confirmed_class", "confirmed_ends"}
PDE_FIELDS = CONFIRMED_FIELDS | {"pde_ci", "pde_class", "pde_ends", "agree_pde", "ends_within",
                                 "agree_pde_global", "agree_confirmed_pde", "confirmed_ends_within"}
END_STATUSES = {"closed", "open at bound", "not converged", "discontinuity", "failed fits"}


@pytest.fixture(scope="module")
def results_dir() -> Path:
    """The folder ``$HEMOLIB_RESULTS`` (skip when unset; a missing folder fails)."""
    value = os.environ.get("HEMOLIB_RESULTS")
    if not value:
        pytest.skip("HEMOLIB_RESULTS is not set: the checks of the pipeline's results need a "
                    "finished pipeline (make test runs them on results/quick)")
    path = Path(value)
    if not path.is_dir():
        pytest.fail(f"HEMOLIB_RESULTS = {value!r} is not a folder")
    return path


def summary(results_dir: Path, notebook: str) -> dict:
    path = results_dir / notebook / "summary.json"
    assert path.is_file(), f"{path} is missing: notebook {notebook} did not finish"
    return json.loads(path.read_text())


def finite(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def same_ends(a, b) -> bool:
    """Two intervals with the same open ends and closed ends equal up to rounding."""
    return all((x is None and y is None) or (x is not None and y is not None
                                             and math.isclose(x, y, rel_tol=TOLERANCE))
               for x, y in zip(a, b))


def assert_class_matches_ends(ci, cls, where):
    """An interval with two closed ends (numbers) is identifiable, one practically
    non-identifiable, none non-identifiable; every closed end is finite, in order."""
    assert len(ci) == 2 and all(e is None or finite(e) for e in ci), where
    closed = sum(e is not None for e in ci)
    assert cls == CLASSES[2 - closed], where
    if closed == 2:
        assert ci[0] < ci[1], where


def test_emulator_accuracy(results_dir):
    found = summary(results_dir, "01_emulator_accuracy")
    assert set(found) == set(MODELS)
    for model, outputs in found.items():
        assert set(outputs) == set(DEFAULT_OUTPUTS)
        for qoi, entry in outputs.items():
            where = f"{model} {qoi}"
            assert set(entry) == {"explained_variance", "msre_median", "msre_max", "n_test",
                                  "n_train"}, where
            ratios = entry["explained_variance"]
            assert ratios and all(finite(r) and 0 <= r <= 1 for r in ratios), where
            assert all(a >= b for a, b in zip(ratios, ratios[1:])), where  # principal order
            assert sum(ratios) <= 1 + TOLERANCE, where
            assert finite(entry["msre_median"]) and finite(entry["msre_max"]), where
            assert 0 <= entry["msre_median"] <= entry["msre_max"], where
            assert entry["msre_median"] < MSRE_MEDIAN_BOUND, where
            assert entry["n_test"] > 0 and entry["n_train"] > 0, where


def test_sensitivity_indices(results_dir):
    """Exact indices from the coefficients: in [0, 1], first order at most total, first-order
    sums at most 1 and total sums (per component) at least 1."""
    found = summary(results_dir, "02_sensitivity")
    assert set(found) == set(MODELS)
    for model, entry in found.items():
        names = list(parameter_space(model).names)
        assert set(entry) == {"param_names", "pc", "pointwise_mean"}
        assert entry["param_names"] == names
        for part in ("pc", "pointwise_mean"):
            assert set(entry[part]) == set(ALL_OUTPUTS), f"{model} {part}"
        for qoi, indices in entry["pc"].items():
            assert set(indices) == {"S1", "ST"}
            assert len(indices["S1"]) == len(indices["ST"]) > 0
            for s1, st in zip(indices["S1"], indices["ST"]):
                where = f"{model} {qoi} per component"
                assert len(s1) == len(st) == len(names), where
                assert all(finite(v) and -TOLERANCE <= v <= 1 + TOLERANCE for v in s1 + st), where
                assert all(a <= b + TOLERANCE for a, b in zip(s1, st)), where
                assert sum(s1) <= 1 + TOLERANCE and sum(st) >= 1 - TOLERANCE, where
        for qoi, indices in entry["pointwise_mean"].items():
            where = f"{model} {qoi} point-wise mean"
            s1, st = indices["S1"], indices["ST"]
            assert len(s1) == len(st) == len(names), where
            assert all(finite(v) and -TOLERANCE <= v <= 1 + TOLERANCE for v in s1 + st), where
            assert all(a <= b + TOLERANCE for a, b in zip(s1, st)), where
            assert sum(s1) <= 1 + TOLERANCE, where


def check_row(row: dict, names) -> None:
    where = " ".join(str(row.get(k)) for k in ("dataset", "subset", "fixed_at", "design", "param"))
    assert set(row) == ROW_FIELDS, where
    assert row["param"] in names and row["design"] in DESIGNS, where
    assert row["profile_range"] in RANGES, where
    assert row["fixed_at"] in ("none", "full fit", "truth", "given"), where
    assert finite(row["mle"]) and (row["truth"] is None or finite(row["truth"])), where
    lower, upper = row["range"]
    assert finite(lower) and finite(upper) and lower < upper, where
    assert_class_matches_ends(row["ci"], row["class"], where)
    assert [e is None for e in row["ci"]] == [r is not None for r in row["open"]], where
    assert all(r in (None, "range end", "failed fits") for r in row["open"]), where
    # the interval (an open end reaching the range's edge) lies in the range and holds the MLE
    slack = TOLERANCE * (upper - lower + abs(lower) + abs(upper))
    lo = lower if row["ci"][0] is None else row["ci"][0]
    hi = upper if row["ci"][1] is None else row["ci"][1]
    assert lower - slack <= lo <= row["mle"] <= hi <= upper + slack, where
    assert 0 <= row["rank"] <= row["max_rank"], where
    quality = row["quality"]
    assert set(quality) == QUALITY_FIELDS, where
    assert quality["points"] > 0, where
    assert all(0 <= quality[k] <= quality["points"] for k in ("failed", "repaired", "outside_training")), where
    assert quality["check"] is None or finite(quality["check"]), where
    assert row["local"] is None or set(row["local"]) == {"junction", "interval_local"}, where


def joined_supplements(config: dict) -> list[str]:
    """"<model folder>/<file>" of each supplement an emulator config joins."""
    return ["/".join(Path(item["path"]).parts[-2:]) for item in config["supplements"]]


@pytest.mark.parametrize("model", MODELS)
def test_profile_summaries(results_dir, model):
    found = summary(results_dir, PROFILES[model])
    names = parameter_space(model).names
    for part in ("datasets", "calibration", "config", "study_config", "refinement", *ROW_LISTS):
        assert part in found, part
    # the error-aware analysis' emulators join the supplement; the study's setting's do not
    assert joined_supplements(found["config"]) == [f"{model}/supplement.npz"]
    assert found["study_config"]["supplements"] == []
    assert {k: v for k, v in found["config"].items() if k != "supplements"} == {
        k: v for k, v in found["study_config"].items() if k != "supplements"}
    keys = {}
    for part in ROW_LISTS:
        rows = found[part]
        assert rows, part
        for row in rows:
            check_row(row, names)
        keys[part] = sorted((r["dataset"], r["subset"], r["design"], r["param"]) for r in rows)
        assert len(set(keys[part])) == len(rows), f"{part}: a profile appears twice"
        assert {r["dataset"] for r in rows} == set(found["datasets"]), part
    # the same profiles in every setting
    assert keys["results"] == keys["global_emulators"] == keys["study_setting"] == keys["study_window"]
    for design, entry in found["calibration"].items():
        assert design in DESIGNS
        assert entry["held_out_runs"] > 0 and finite(entry["mahalanobis_per_dof"])
        assert entry["mahalanobis_per_dof"] > 0 and finite(entry["emulator_share"])
    # the published conclusions, checked in every setting on that setting's own rows
    settings = {"study window": "study_window", "study's setting, whole bounds": "study_setting",
                "error-aware, global emulators": "global_emulators", "error-aware, refined": "results"}
    assert set(found["conclusions"]) == set(settings)
    for setting, conclusions in found["conclusions"].items():
        assert conclusions and all(isinstance(c["claim"], str) and isinstance(c["holds"], bool)
                                   for c in conclusions)
        counts = study_report.identifiable_counts(found[settings[setting]])
        by_design = [c for c in conclusions if set(c["numbers"]) == {"D1", "D2", "D3"}]
        assert by_design and all(c["numbers"] == {d: counts.get(d, 0) for d in ("D1", "D2", "D3")}
                                 for c in by_design), setting


def test_simulator_check(results_dir):
    """Every comparison's classes match their intervals and its agreement flags its classes;
    its emulator intervals are the main and global results of notebooks 03 and 04; it checks
    the reduced subset under its designs and the full one under D3, PDE-profiled exactly
    under its PDE designs (and the full one); a confirmed end is closed exactly where its
    status says so; with the main job's PDE profiles (13 points or
    more) the confirmed classes are the PDE profiles' and every closed confirmed end lies
    within 5 % of the PDE interval's width of the PDE profile's."""
    found = summary(results_dir, "05_simulator_check")
    settings = found.pop("settings")
    assert set(found) == set(MODELS)
    for model, results in found.items():
        profiles = summary(results_dir, PROFILES[model])
        first = profiles["datasets"][0]  # notebook 05 checks the first data set
        rows = {part: {(r["design"], r["subset"], r["fixed_at"], r["param"]): r["ci"]
                       for r in profiles[part] if r["dataset"] == first}
                for part in ("results", "global_emulators")}
        assert results
        full = f"{settings['full'][1]}/{settings['full'][0]}/" if settings["full"] else None
        assert full is None or any(key.startswith(full) for key in results), model
        assert {key.split("/")[0] for key in results
                if full is None or not key.startswith(full)} == set(settings["designs"])
        for key, params in results.items():
            assert key.count("/") == 2, f"{model}: {key!r} is not a result key design/subset/fixed_at"
            design, subset, fixed_at = key.split("/")
            assert params
            for name, entry in params.items():
                where = f"{model} {key} {name}"
                assert CHECK_FIELDS <= set(entry), where
                assert set(entry) - CHECK_FIELDS in (set(), CONFIRMED_FIELDS, PDE_FIELDS), where
                profiled = settings["pde_points"] and (design in settings["pde_designs"] or (
                    full is not None and key.startswith(full)))
                assert ("pde_ci" in entry) == bool(profiled), where
                for source in ("emulator", "simulator", "global") + (("pde",) if "pde_ci" in entry else ()):
                    assert_class_matches_ends(entry[f"{source}_ci"], entry[f"{source}_class"], where)
                assert entry["agree"] == (entry["emulator_class"] == entry["simulator_class"]), where
                diff = entry["max_abs_diff_dnll"]
                assert diff is None or (finite(diff) and diff >= 0), where
                if "confirmed_ci" in entry:
                    assert_class_matches_ends(entry["confirmed_ci"], entry["confirmed_class"], where)
                    assert set(entry["confirmed_ends"]) <= END_STATUSES
                    for end, status in zip(entry["confirmed_ci"], entry["confirmed_ends"]):
                        assert (end is not None) == (status == "closed"), where
                if "pde_ci" in entry:
                    assert set(entry["pde_ends"]) <= END_STATUSES
                    assert entry["agree_confirmed_pde"] == (
                        entry["confirmed_class"] == entry["pde_class"]), where
                    assert entry["agree_pde"] == (entry["emulator_class"] == entry["pde_class"]), where
                    assert entry["agree_pde_global"] == (entry["global_class"] == entry["pde_class"]), where
                    assert [e is None for e in entry["ends_within"]] == [
                        None in pair for pair in zip(entry["emulator_ci"], entry["pde_ci"])], where
                for part, source in (("results", "emulator"), ("global_emulators", "global")):
                    assert same_ends(entry[f"{source}_ci"], rows[part][design, subset, fixed_at, name]), where
                if "pde_ci" in entry and settings["pde_points"] >= 13:  # the main job's profiles
                    assert entry["agree_confirmed_pde"], f"{where}: confirmed and PDE classes differ"
                    assert False not in entry["confirmed_ends_within"], (
                        f"{where}: a confirmed end lies beyond 5 % of the PDE interval's width")


STATISTICS = {"coverage", "band", "upper", "identifiable_fraction", "coverage_identifiable",
              "n_identifiable", "covered_identifiable", "median_width", "bias", "n", "failed",
              "identifiable_replicates"}


def test_coverage_study(results_dir):
    """Every setting has its replicates, its coverage below its one-sided bound and inside its
    band, fractions in [0, 1]; m counts the error-aware settings identifiable in at least half the replicates."""
    found = summary(results_dir, "06_coverage")
    replicates = found["settings"]["replicates"]
    m = 0
    for model in found["settings"]["configs"]:
        names = parameter_space(model).names
        for weighting, by_design in found[model].items():
            assert weighting in ("error-aware", "study")
            for design, by_subset in by_design.items():
                assert design in DESIGNS
                for by_noise in by_subset.values():
                    for by_row in by_noise.values():
                        for stats in by_row.values():
                            for name, s in stats.items():
                                where = (model, weighting, design, name)
                                assert name in names and set(s) == STATISTICS, where
                                assert s["n"] + s["failed"] == replicates, where
                                if not s["n"]:
                                    continue
                                low, high = s["band"]
                                assert 0 <= low <= s["coverage"] <= s["upper"] <= high <= 1, where
                                assert len(s["identifiable_replicates"]) == s["n_identifiable"]
                                assert 0 <= s["identifiable_fraction"] <= 1, where
                                assert s["n_identifiable"] == round(
                                    s["identifiable_fraction"] * s["n"]), where
                                assert 0 <= s["covered_identifiable"] <= s["n_identifiable"]
                                assert (s["median_width"] is None) == (s["n_identifiable"] == 0)
                                assert s["median_width"] is None or s["median_width"] > 0
                                assert finite(s["bias"]), where
                                m += weighting == "error-aware" and s["identifiable_fraction"] >= 0.5
    assert found["m"] == m
    # the PDE-confirmed replicates: paired counts that add up, two decided ends per replicate
    arm = found["settings"]["pde_replicates"]
    if arm["replicates"] and arm["settings"]:  # settings named: each is re-analysed
        assert found["pde_replicates"]
    for r in found["pde_replicates"]:
        assert 0 < r["n"] <= arm["replicates"], r
        assert r["both"] + r["emulator_only"] == r["emulator"], r
        assert r["both"] + r["pde_only"] == r["pde"], r
        assert r["both"] + r["emulator_only"] + r["pde_only"] + r["neither"] == r["n"], r
        assert sum(r["end_statuses"].values()) >= 2 * r["n"], r  # replicates paired or not
        assert set(r["end_statuses"]) <= END_STATUSES, r
        assert r["pde"] / r["n"] <= r["pde_upper"] <= 1 and r["simulations"] > 0, r
    for model, config in found["settings"]["configs"].items():  # those of 03/04's main result
        assert joined_supplements(config) == [f"{model}/supplement.npz"]
    # which emulators each truth and design used: refined (with its record) or global
    refinement = found["settings"]["refinement"]
    for model in found["settings"]["configs"]:
        used, local = refinement["used"][model], refinement["local"][model]
        assert all(w == "global" for by_row in used.get("study", {}).values() for w in by_row.values())
        for design, by_row in used["error-aware"].items():
            for row, which in by_row.items():
                records = [e for e in local if (e["design"], str(e["row"])) == (design, row)]
                assert which == ("refined" if refinement["runs"][model] else "global"), (model, row)
                assert len(records) == (which == "refined"), (model, design, row)
                for e in records:
                    assert e["simulated"] == refinement["runs"][model] >= e["runs"] > 0
                    assert e["kind"] in ("local", "global")
    # the slices through a truth of a model with settings below nominal: the simulator
    # reproduces the test set's noise-free data there (-LL 0), the emulators' minimum is theirs
    for model, slices in found["slices"].items():
        assert slices, model
        for entry in slices:
            assert entry["simulator_at_truth"] < 1e-12, (model, entry)
            assert entry["emulator_at_truth"] >= 0 and entry["simulator_largest_jump"] >= 0
            assert abs(entry["emulator_minimum_at"]) <= found["settings"]["slices"]["half_width"]


def test_your_data(results_dir):
    """Notebook 07 on the shipped synthetic patient: its answer confirmed with the PDE
    (unless quick), classes match closed ends, the MLE lies in
    its intervals, only non-identifiable parameters are held, every parameter reported
    identifiable has its true value inside its 99.9 % interval, and the PDE at the estimate
    leaves residuals of the generating noise's size (RMS / sd in [0.8, 1.25]); the second
    patient's two recordings (noise estimated): its identifiable true values and true clock
    offset inside their 99.9 % intervals, RMS / generating sd in [0.75, 1.33]."""
    found = summary(results_dir, "07_your_data")
    names = list(parameter_space(found["model"], found["setup"]["bounds"]).names)
    assert [row["name"] for row in found["parameters"]] == names
    for row in found["parameters"]:
        steps = [("full", row)] + ([("calibrated", row["calibrated"])] if "calibrated" in row
                                   else [])
        for step, entry in steps:
            where = f"07 {step} {row['name']}"
            main, wide = entry["ci"][str(found["class_level"])], entry["ci"]["0.999"]
            assert_class_matches_ends(main, entry["class"], where)
            for low, high in (main, wide):
                assert (low is None or low <= entry["mle"]) and (
                    high is None or entry["mle"] <= high), where
            assert (wide[0] is None or main[0] is not None and wide[0] <= main[0]) and (
                wide[1] is None or main[1] is not None and main[1] <= wide[1]), where
        if row["held_at"] is not None:
            assert row["class"] != "identifiable" and "calibrated" not in row, row["name"]
    assert found["conditional"] == bool(found["held"])
    confirmation = found["confirmation"]
    if found["settings"]["confirm"]:  # the main job's; quick mode leaves it to notebooks 03-05
        assert confirmation["confirmed"] == ["full", "reduced"][:1 + found["conditional"]], (
            "not confirmed")
    check = found["truth_check"]
    assert check is not None and check["contains_truth"], "no truth check on the example"
    missed = [key for key, inside in check["contains_truth"].items() if not inside]
    assert not missed, f"true values outside their 99.9 % intervals: {missed}"
    for qoi, ratio in check["rms_over_generating_sd"].items():
        assert 0.8 <= ratio <= 1.25, f"{qoi}: RMS / generating sd = {ratio:.3f}"
    second = found["two_files"]  # MRI flows and a catheter on another clock, noise estimated
    check = second["truth_check"]
    assert check["contains_truth"] and all(check["contains_truth"].values()), check
    assert all(0.75 <= r <= 1.33 for r in check["rms_over_generating_sd"].values()), check
    assert check["offsets"] and all(o["inside"] for o in check["offsets"].values()), check
    assert all(c["source"] == "estimated" for c in second["noise"]["columns"].values())


def test_notebook_05_on_a_dask_cluster_gives_the_pipelines_summary(results_dir, tmp_path):
    """``python -m hemolib run --only 05 --scheduler`` against a 2-worker LocalCluster over TCP
    on loopback (worker processes), from the profiles notebooks 03 and 04 saved, simulating
    its PDE runs afresh: the summary.json of the pipeline's own run of notebook 05 (same mode,
    local processes)."""
    import shutil

    distributed = pytest.importorskip("distributed")
    from hemolib.cli import main
    from hemolib.pipeline import QUICK

    ours = summary(results_dir, "05_simulator_check")
    if any(ours["settings"][k] != v for k, v in QUICK["05_simulator_check"].items()
           if k in ours["settings"]):
        pytest.skip("the cluster check repeats notebook 05 in quick mode: run it on the quick "
                    "pipeline's results (make test)")
    for notebook in PROFILES.values():
        (tmp_path / notebook).mkdir()
        for saved in (results_dir / notebook).glob("profiles*.npz"):
            shutil.copy(saved, tmp_path / notebook / saved.name)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert main(["run", "--only", "05", "--quick", "--results", str(tmp_path),
                     "--scheduler", cluster.scheduler_address]) == 0
    assert json.loads((tmp_path / "05_simulator_check" / "summary.json").read_text()) == ours
