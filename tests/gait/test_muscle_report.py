"""The contact comparison against measured loads (muscle_report.compare_contact) on synthetic runs: its RMS, R²,
stance share, peaks and terminal-swing figures, and a failed run."""

import json

import numpy as np
import pytest

from knee_fmu.core.constants import GRAVITY
from knee_fmu.gait.muscle_report import compare_contact, comparison_table


def _run(tmp_path, medial, lateral, t, completed=True):
    d = tmp_path / "run"
    d.mkdir(exist_ok=True)
    rows = ["time,Knee.contact.medial.force,Knee.contact.lateral.force,Gait.gait.in_stance"]
    rows += [f"{x},{m},{q},{1 if x < 0.6 else 0}" for x, m, q in zip(t, medial, lateral)]
    (d / "results.csv").write_text("\n".join(rows) + "\n")
    (d / "summary.json").write_text(json.dumps({"completed": completed, "message": "stopped", "cycle_s": 1.0,
                                                "trial_stance_s": 0.6}))
    return d


def test_comparison_figures(tmp_path):
    t = np.linspace(0.0, 1.0, 1001)
    meas_m = 600.0 + 300.0 * np.sin(2 * np.pi * t)
    meas_l = 300.0 + 100.0 * np.cos(2 * np.pi * t)
    kcf = tmp_path / "kcf.csv"
    tk = np.linspace(-0.2, 1.3, 301)
    lines = ["time,medial_N,lateral_N"] + [f"{x + 2.0},{600.0 + 300.0 * np.sin(2 * np.pi * x)},"
                                           f"{300.0 + 100.0 * np.cos(2 * np.pi * x)}" for x in tk]
    kcf.write_text("\n".join(lines) + "\n")
    run = _run(tmp_path, meas_m + 50.0, 2.0 * meas_l, t)          # medial offset 50 N; lateral doubled
    m = compare_contact(run, kcf, heel_strike=2.0, body_mass=70.0)
    assert m["medial_rms_N"] == pytest.approx(50.0, rel=1e-6)
    assert m["medial_r2"] == pytest.approx(1.0) and m["lateral_r2"] == pytest.approx(1.0)
    lat = 300.0 + 100.0 * np.cos(2 * np.pi * tk[(tk >= 0) & (tk <= 1)])
    assert m["lateral_rms_N"] == pytest.approx(np.sqrt(np.mean(lat ** 2)), rel=1e-3)
    assert 0.5 < m["medial_share_measured"] < m["medial_share_model"] + 0.2
    bw = 70.0 * GRAVITY
    assert m["terminal_swing_measured_bw"] == pytest.approx(max(600.0 + 300.0 * np.sin(2 * np.pi * x) + 300.0
                                                                + 100.0 * np.cos(2 * np.pi * x)
                                                                for x in tk if 0.9 <= x <= 1.0) / bw, rel=1e-6)
    assert "| run |" not in comparison_table({"trial": m}) and "50 N" in comparison_table({"trial": m})
    failed = _run(tmp_path, meas_m, meas_l, t, completed=False)
    assert "failed" in compare_contact(failed, kcf, 2.0, 70.0)


def test_reserves_are_reported(tmp_path):
    """Frames the muscles cannot solve alone (a reserve over muscles.RESERVE_REPORT) are counted in the comparison."""
    from knee_fmu.gait.muscle_report import reserve_summary
    from knee_fmu.gait.muscles import RESERVE_REPORT

    t = np.linspace(0.0, 1.0, 11)
    knee = np.zeros_like(t)
    knee[3] = -2.5 * RESERVE_REPORT
    res = {"time": t, "Gait.gait.reserve_moment.hip": 0.1 * np.ones_like(t), "Gait.gait.reserve_moment.knee": knee,
           "Gait.gait.reserve_moment.ankle": np.zeros_like(t)}
    r = reserve_summary(res)
    assert r["reserve_knee_max_Nm"] == pytest.approx(2.5 * RESERVE_REPORT) and r["reserve_hip_max_Nm"] == pytest.approx(0.1)
    assert r["reserve_samples_over_limit"] == 1 and r["samples_total"] == 11
    assert reserve_summary({"time": t}) == {}


def test_emg_agreement_is_the_share_of_force_inside_the_bands():
    from knee_fmu.gait.muscle_report import EMG_BANDS, emg_agreement, emg_table, in_band

    phase = np.arange(200) / 200
    mask = in_band(phase, EMG_BANDS["gastrocnemius"])       # 10-50 %, ends included
    assert mask.sum() == 81 and mask[20] and mask[100] and not mask[19] and not mask[101]
    result = {"phase": phase, "gastrocnemius": np.where(mask, 300.0, 0.0), "vastii": np.full(200, 50.0),
              "hamstrings": np.zeros(200), "dorsiflexors": np.where(mask, 0.0, 10.0)}
    a = emg_agreement(result)
    assert a["gastrocnemius"]["inside_share"] == 1.0 and a["gastrocnemius"]["peak_N"] == 300.0
    assert a["dorsiflexors"]["inside_share"] < 1.0          # off exactly where the gastrocnemius band is on
    assert abs(a["vastii"]["inside_share"] - a["vastii"]["band_share"]) < 1e-12     # a constant force scores the band's share
    assert a["hamstrings"]["inside_share"] is None
    assert "plantarflexors" not in a                        # no such group in the result
    table = emg_table({"t": result})
    assert "| gastrocnemius | 10-50 | 0.41 | 1.00 |" in table and "| hamstrings | 0-15, 80-100 | 0.35 | - |" in table
