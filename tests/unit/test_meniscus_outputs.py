"""The meniscal rims' part of each compartment's contact force is reported: API result, ``knee-fmu solve`` JSON and
the FMU's outputs (``contact.<side>.meniscus_force``), and is zero in a model without menisci."""

from __future__ import annotations

import numpy as np
import pytest

from knee_fmu import solve_equilibrium
from knee_fmu.cli.main import solve_report
from knee_fmu.solve.outputs import fmu_outputs, output_names


@pytest.fixture(scope="module")
def rims(default_model):
    return default_model           # the default: meniscus.kind = "rim"


def test_rims_carry_part_of_the_loaded_contact(rims):
    res = solve_equilibrium(rims, np.radians(30.0), 200.0)
    for side in ("medial", "lateral"):
        c = res.contact[side]
        assert 0.0 < c.meniscus_force < c.force, side
    report = solve_report(rims, res)
    outputs = fmu_outputs(rims, res)
    for side in ("medial", "lateral"):
        assert report[f"contact_{side}_meniscus_force_N"] == pytest.approx(res.contact[side].meniscus_force, abs=1e-6)
        assert outputs[f"contact.{side}.meniscus_force"] == res.contact[side].meniscus_force


def test_no_menisci_no_meniscus_force(model):
    res = solve_equilibrium(model, np.radians(30.0), 200.0)
    assert model.meniscus == "none"
    assert all(res.contact[s].meniscus_force == 0.0 for s in ("medial", "lateral"))
    assert fmu_outputs(model, res)["contact.medial.meniscus_force"] == 0.0


def test_fmu_contract_lists_the_meniscus_outputs(rims):
    from knee_fmu.fmu.knee_slave import REAL_OUTPUT_NAMES

    for side in ("medial", "lateral"):
        assert f"contact.{side}.meniscus_force" in REAL_OUTPUT_NAMES
        assert f"contact.{side}.meniscus_force" in output_names(rims)
