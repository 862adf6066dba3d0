"""Every report figure rendered from a small run and checked through matplotlib's objects.

Checks: number of panels, every axis labelled with a quantity and a unit "(...)", legend labels present,
unique and specific (no generic "ligament"), reference data in the legends, one unit per axis, toe-off
marked, Monte Carlo passive bands over the nominal range, Sobol bars with confidence intervals.
The battery is a small subset (passive flexion every 5 deg, laxity at 0 and 90 deg); the Monte Carlo
has 3 samples of that subset; the Sobol indices come from a small Saltelli run of a test function; the
gait result is synthetic (two seconds of smooth signals with a stance/swing flag).
"""

import re

import numpy as np
import pytest

from knee_fmu.core.constants import LIGAMENT_NAMES
from knee_fmu.report.plotting import BUNDLE_GROUPS, bundle_style, pyplot

# matplotlib (about 1.5 s to import) is imported by the first test that draws, on the Agg backend (plotting.pyplot),
# not when the suite is collected

UNIT = re.compile(r"\((deg|mm|mm2|N|N\.m|BW|%|MPa|-|s)\)")
SMALL_ANGLES = (0, 90)


def _panels(fig):
    """Data axes of a figure (colour bars excluded)."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def _legend_labels(ax):
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def check_figure(fig, n_panels, legends=True, categorical=False):
    """Common checks (``categorical``: both axes are names, labelled without units); returns {axes title: legend labels}."""
    axes = _panels(fig)
    assert len(axes) == n_panels, [ax.get_title() for ax in axes]
    out = {}
    for ax in axes:
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert label and (categorical or UNIT.search(label)), f"axis label without a unit: {label!r} in {ax.get_title()!r}"
        assert "/" not in ax.get_ylabel().split("(")[-1], f"two units on one axis: {ax.get_ylabel()!r}"
        labels = _legend_labels(ax)
        if legends:
            assert labels, f"no legend in {ax.get_title()!r}"
        assert len(labels) == len(set(labels)), f"duplicate legend labels in {ax.get_title()!r}: {labels}"
        assert all(lab and not lab.startswith("_") and lab.lower() != "ligament" for lab in labels), labels
        out[ax.get_title()] = labels
    pyplot().close(fig)
    return out


def _battery(model, passive_flexion, laxity_test, report_rows, Battery):
    from knee_fmu.solve.protocols import LOAD_CASES

    passive = passive_flexion(model, step_deg=5.0)
    by_angle = {float(a): r for a, r in zip(passive.angles_deg, passive.results)}
    laxity = [laxity_test(model, by_angle[float(a)], case) for case in LOAD_CASES for a in SMALL_ANGLES]
    return Battery(passive, laxity, report_rows(model, passive, laxity))


def test_bundle_styles_are_distinct_and_grouped():
    styles = [bundle_style(n) for n in LIGAMENT_NAMES]
    assert len({(s["color"], str(s["ls"])) for s in styles}) == len(LIGAMENT_NAMES)
    assert sorted(n for _, names in BUNDLE_GROUPS for n in names) == sorted(LIGAMENT_NAMES)
    for _, names in BUNDLE_GROUPS:          # within a panel, colours differ as well as styles
        assert len({bundle_style(n)["color"] for n in names}) == len(names)


@pytest.fixture(scope="module")
def validation_figs(model, small_battery):
    """validation_figures of the small battery, rendered once for the tests that only read them."""
    from knee_fmu.report.validation import validation_figures

    figs = validation_figures(model, small_battery)
    yield figs
    for f in figs.values():
        pyplot().close(f)


def test_validation_figures(validation_figs):
    figs = validation_figs
    assert set(figs) == {"passive_flexion.png", "passive_contact_profile.png", "passive_strain.png", "laxity.png"}
    pf = check_figure(figs["passive_flexion.png"], 3)
    rot = pf["passive secondary rotations"]
    assert any(lab.startswith("reference adduction") for lab in rot) and any(lab.startswith("reference internal") for lab in rot)
    assert sum(lab.startswith("reference") for lab in pf["ACL tibial attachment (femur frame)"]) == 3
    contact = pf["compartment contact force"]
    assert any("implant" in lab for lab in contact) and {"seed model medial", "seed model lateral"} <= set(contact)
    prof = check_figure(figs["passive_contact_profile.png"], 4)
    assert any("Fukubayashi" in lab for lab in next(v for k, v in prof.items() if k.startswith("contact area")))
    pressure = prof["contact pressure, mean and peak"]
    assert {"model medial mean", "model medial peak", "model lateral mean", "model lateral peak"} <= set(pressure)
    assert sum("cadaver" in lab for lab in pressure) == 4                   # mean and peak, intact and menisci removed
    assert any(lab.startswith("IR change target") for lab in prof["passive secondary rotations"])
    strain = check_figure(figs["passive_strain.png"], len(BUNDLE_GROUPS))
    names = [lab for labels in strain.values() for lab in labels if not lab.startswith("strain limit")]
    assert sorted(names) == sorted(LIGAMENT_NAMES)
    lax = check_figure(figs["laxity.png"], 3)
    assert any(lab == "anterior 100 N: literature range at this angle" for lab in lax["AP drawer, 100 N"])
    # per-angle ranges are bars at their angles, not a band joining them (which drew false spikes between angles)
    ax = next(a for a in figs["laxity.png"].axes if a.get_title() == "axial torque, 5 N.m")
    assert not ax.collections or all(type(c).__name__ == "LineCollection" for c in ax.collections)
    prof_ax = next(a for a in figs["passive_contact_profile.png"].axes if a.get_title().startswith("contact area"))
    assert prof_ax.get_ylim()[1] < 300.0                    # the 575 mm2 cadaver value sits in the inset, not on these axes


def test_model_comparison_figure(model, small_battery):
    """Two models side by side: one line per model (and compartment), references once each."""
    from dataclasses import replace

    from knee_fmu.report.validation import comparison_figure

    other = replace(model, source=str(model.source).replace("planes_knee", "renamed_knee"))
    fig = comparison_figure([(model, small_battery), (other, small_battery)])
    axes = _panels(fig)
    ir_lines = [ln for ln in axes[0].get_lines() if ln.get_label().endswith(".toml")]
    assert [ln.get_linestyle() for ln in ir_lines] == ["-", "--"]          # one line style per model
    labels = check_figure(fig, 4)
    assert {"planes_knee.toml", "renamed_knee.toml"} <= set(labels["passive internal rotation"])
    assert {"planes_knee.toml medial", "renamed_knee.toml lateral"} <= set(labels["compartment contact force"])
    assert any("cadaver" in lab for lab in labels["mean contact pressure"])


def test_passive_reference_colour_matched(validation_figs):
    from matplotlib.colors import to_hex

    figs = validation_figs
    ax = _panels(figs["passive_flexion.png"])[0]
    lines = {ln.get_label(): to_hex(ln.get_color()) for ln in ax.get_lines()}
    bars = {c.get_label(): to_hex(c.lines[0].get_color()) for c in ax.containers}
    assert bars[next(k for k in bars if k.startswith("reference adduction"))] == lines["model adduction"]
    assert bars[next(k for k in bars if k.startswith("reference internal"))] == lines["model internal rotation"]
    # legends sit below the axes, outside the data area (never over the bands)
    for a in _panels(figs["laxity.png"]):
        assert a.get_legend().get_bbox_to_anchor().y1 < a.bbox.y0 + 1


def _gait_result(n=400):
    from knee_fmu.cosim.results import CosimResult

    t = np.linspace(0.0, 1.0, n)
    phase = t.copy()
    cols = {"time": t, "Gait.gait.phase": phase, "Gait.gait.in_stance": (phase < 0.62).astype(float),
            "Gait.knee.flexion": np.radians(5 + 30 * np.sin(np.pi * phase) ** 2 + 30 * np.exp(-((phase - 0.72) / 0.08) ** 2)),
            "Gait.quadriceps.force": 400 * np.exp(-((phase - 0.15) / 0.05) ** 2),
            "Gait.gait.unbalanced_flexor_moment": 20 * np.exp(-((phase - 0.45) / 0.1) ** 2),
            "Knee.contact.medial.force": 1500 * np.exp(-((phase - 0.45) / 0.12) ** 2) + 100,
            "Knee.contact.lateral.force": 500 * np.exp(-((phase - 0.2) / 0.12) ** 2) + 50,
            "Knee.patellar_tendon.force": 380 * np.exp(-((phase - 0.15) / 0.05) ** 2)}
    for k, n_ in enumerate(LIGAMENT_NAMES):
        cols[f"Knee.ligament.{n_}.force"] = 50 * (1 + np.sin(2 * np.pi * phase + k))
    for k, c in enumerate(("adduction", "internal_rotation")):
        cols[f"Knee.tibia.{c}"] = np.radians(3 * (k + 1) * np.sin(2 * np.pi * phase))
    for k, c in enumerate(("anterior", "superior", "lateral")):
        cols[f"Knee.tibia.{c}"] = 0.002 * (k + 1) * np.cos(2 * np.pi * phase)
    return CosimResult(columns=cols, completed=True, steps=n - 1, simulated_s=1.0)


def test_gait_figures():
    from knee_fmu.report.cosim import gait_figures

    figs = gait_figures(_gait_result(), 77.5)
    assert set(figs) == {"contact_bw.png", "ligament_forces.png", "secondary_kinematics.png", "quadriceps_force.png",
                         "muscle_forces.png"}
    check_figure(figs["muscle_forces.png"], 1)                 # the recorded muscles, one panel each (here the quadriceps)
    contact = check_figure(figs["contact_bw.png"], 1)
    labels = next(iter(contact.values()))
    assert any("Kutzner" in lab for lab in labels) and any(lab.startswith("toe-off") for lab in labels)
    assert {"model medial", "model lateral", "model total"} <= set(labels)
    ligs = check_figure(figs["ligament_forces.png"], len(BUNDLE_GROUPS))
    shown = [lab for labels in ligs.values() for lab in labels if lab in LIGAMENT_NAMES]
    assert sorted(shown) == sorted(LIGAMENT_NAMES)          # every bundle named once, none "ligament"
    assert all(any(lab.startswith("toe-off") for lab in labels) for labels in ligs.values())
    # (a figure closed by check_figure keeps its axes and artists: the checks below read the same figures)
    kin = check_figure(figs["secondary_kinematics.png"], 2)
    ylabels = [ax.get_ylabel() for ax in _panels(figs["secondary_kinematics.png"])]
    assert ylabels == ["rotation (deg)", "translation (mm)"], (ylabels, kin)
    q_axes = _panels(figs["quadriceps_force.png"])
    assert [ax.get_ylabel() for ax in q_axes] == ["force (N)", "moment (N.m)"]
    check_figure(figs["quadriceps_force.png"], 2)
    # toe-off at the stance flag's 1 -> 0 (62 % of the cycle)
    ax = _panels(figs["contact_bw.png"])[0]
    toe = [ln for ln in ax.get_lines() if ln.get_label().startswith("toe-off")]
    assert len(toe) == 1 and abs(toe[0].get_xdata()[0] - 62.0) < 0.5
    for f in list(figs.values()):
        pyplot().close(f)


def test_montecarlo_figures(model, small_battery):
    from knee_fmu.solve.protocols import Battery, laxity_test, passive_flexion, report_rows
    from knee_fmu.studies.montecarlo import analyse
    from knee_fmu.studies.montecarlo_report import mc_figures
    from knee_fmu.studies.outcomes import battery_outcomes, outcome_info, passive_curves
    from knee_fmu.studies.parameters import apply_parameters, draw_samples

    params = ["aACL.slack_length", "LCL.slack_length"]
    X, clip, _ = draw_samples(model, 3, 5, params, 1000.0, 0.003)
    rows = {}
    for i, x in enumerate(X):
        m = apply_parameters(model, params, x)
        b = _battery(m, passive_flexion, laxity_test, report_rows, Battery)
        rows[i] = {"status": "ok", "params": x.tolist(), "outcomes": battery_outcomes(b.rows), "curves": passive_curves(m, b)}
    info = outcome_info(small_battery.rows)
    doc = analyse(model, params, list(info), info, battery_outcomes(small_battery.rows), X, clip, rows, 3, 5, 1000.0, 0.003)
    figs = mc_figures(doc, rows, small_battery, model)
    assert {"mc_fig_s1_anterior_posterior.png", "mc_fig_s2_axial_rotation.png", "mc_fig_s3_ab_adduction.png",
            "mc_r_heatmap.png", "mc_laxity_bands.png", "mc_passive_bands.png"} == set(figs)
    for name in ("mc_fig_s1_anterior_posterior.png", "mc_fig_s2_axial_rotation.png", "mc_fig_s3_ab_adduction.png"):
        axes = _panels(figs[name])
        assert all(ax.get_ylabel() == "Pearson r (-)" for ax in axes)
        pyplot().close(figs[name])
    check_figure(figs["mc_r_heatmap.png"], 1, legends=False, categorical=True)
    check_figure(figs["mc_laxity_bands.png"], 6, legends=False)
    pb = figs["mc_passive_bands.png"]
    end = float(small_battery.passive.angles_deg[-1])
    for ax in _panels(pb):
        bands = [c for c in ax.collections if c.get_label().endswith("samples min-max")]
        assert bands and all(abs(c.get_paths()[0].vertices[:, 0].max() - end) < 1e-9 for c in bands), end
    labels = check_figure(pb, 3)
    assert any("reference" in lab for lab in labels["secondary rotations"])
    assert any("implant" in lab for lab in labels["compartment contact force"])


def test_sobol_figure(tmp_path):
    from matplotlib.container import BarContainer

    from knee_fmu.studies.execution import Runner, SampleStore, plan_execution
    from knee_fmu.studies.sobol import run_saltelli, sobol_figure, write_sobol_figure
    from tests.studies.helpers import ishigami_task

    problem = {"num_vars": 3, "names": ["x1", "x2", "x3"], "bounds": [[-np.pi, np.pi]] * 3}
    with SampleStore(tmp_path / "s.jsonl", {"study": "ishigami"}) as store:
        idx, X, Y, rows = run_saltelli(problem, ishigami_task, None, ["y", "x1_only"], store, Runner(plan_execution("serial")),
                                       base_n=64, seed=2, progress=False, num_resamples=50)
    doc = {"parameters": problem["names"], "outcomes": ["y", "x1_only"], "base_n": 64, "evaluations": X.shape[0],
           "conf_level": 0.95, "blocks_used": {"y": 64, "x1_only": 64}, "blocks_total": 64,
           **{k: np.asarray(idx[k]).tolist() for k in ("S1", "ST", "S1_conf", "ST_conf")}}
    fig = sobol_figure(doc)
    axes = _panels(fig)
    assert len(axes) == 2
    assert [ax.get_title().split(" (")[0] for ax in axes] == ["x1_only", "y"]     # largest ST first
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["S1 (first order)", "ST (total)"]
    assert "confidence" in fig.legends[0].get_title().get_text()
    for ax in axes:
        j = doc["outcomes"].index(ax.get_title().split(" (")[0])
        assert ax.get_ylabel() == "Sobol index (-)"
        assert [t.get_text() for t in ax.get_xticklabels()] == ["x1", "x2", "x3"]
        bars = [c for c in ax.containers if isinstance(c, BarContainer)]
        heights = [[p.get_height() for p in c.patches] for c in bars]
        assert np.allclose(heights[0], idx["S1"][j]) and np.allclose(heights[1], idx["ST"][j])
        # error bars = the confidence half-widths
        err = [c.errorbar.lines[2][0].get_segments() for c in bars]
        assert np.allclose([s[1, 1] - s[0, 1] for s in err[1]], 2 * np.asarray(idx["ST_conf"][j]))
    pyplot().close(fig)
    assert write_sobol_figure(doc, tmp_path).name == "sobol_indices.png"


def test_gait_summary_largest_stance_mean_pressure_is_not_only_at_the_total_peak():
    """Two stance peaks: the largest mean pressure (force / area) is found at the second even where the total peaks first."""
    from knee_fmu.report.cosim import gait_summary

    res = _gait_result()
    phase = res.columns["Gait.gait.phase"]
    res.columns["Knee.contact.lateral.force"] = 2500 * np.exp(-((phase - 0.15) / 0.05) ** 2) + 50   # total peaks at 0.15
    area = np.full_like(phase, 2e-4)
    area[np.abs(phase - 0.45) < 0.02] = 5e-5         # the medial area drops at the second (push-off) peak
    res.columns["Knee.contact.medial.area"] = area
    res.columns["Knee.contact.lateral.area"] = np.full_like(phase, 2e-4)
    s = gait_summary(res, 77.5)
    med = res.columns["Knee.contact.medial.force"]
    stance = phase < 0.62
    assert s["max_stance_medial_mean_pressure_MPa"] == pytest.approx((med / area)[stance].max() / 1e6)
    assert s["max_stance_medial_mean_pressure_MPa"] > 4 * s["peak_stance_medial_mean_pressure_MPa"]
