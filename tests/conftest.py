import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("KNEE_FMU_SHARED", ROOT.parent / "shared"))
REFERENCE_STL = SHARED / "reference" / "lenhart2015-R-femur-cartilage.stl"


@pytest.fixture(scope="session")
def model():
    from knee_fmu import load_model

    return load_model()


@pytest.fixture(scope="session")
def unloaded_30(model):
    import numpy as np

    from knee_fmu import solve_equilibrium

    return solve_equilibrium(model, np.radians(30.0))
