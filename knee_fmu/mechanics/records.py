"""Columns of the element records the kernels fill (per bundle, per compartment, misc), and the face record."""

from __future__ import annotations

from ..core.jit import njit

# per-bundle record (n_lig, N_LIG_COLS)
LIG_LENGTH, LIG_STRAIN, LIG_TENSION = 0, 1, 2
LIG_FLEXION_ARM = 3     # flexion generalized force per newton of tension (tibia end), m
LIG_PATELLA_ARM = 4     # patella generalized force per newton of tension (patellar bundles), 1
N_LIG_COLS = 5
# per-compartment record (2, N_CON_COLS), tibia frame
CON_FORCE = 0           # N, normal force magnitude
CON_COP_X, CON_COP_Y, CON_COP_Z = 1, 2, 3   # N.m, force-weighted centre of pressure on the tibial surface (divide by CON_FORCE)
CON_AREA = 4            # m2, loaded area
CON_PEAK = 5            # Pa, peak pressure
CON_FACES = 6           # faces in contact
CON_MENISCUS = 7        # N, the meniscal rims' part of CON_FORCE (mechanics.meniscus; 0 without menisci)
N_CON_COLS = 8
# misc record (N_MISC,), femur frame, about the tibia origin
MISC_FORCE = 0          # 3: force of the knee structures (ligaments + contact) on the tibia, N
MISC_MOMENT = 3         # 3: their moment, N.m
MISC_QUAD_ARM = 6       # vastii generalized force on the patella per newton
MISC_CONTACT_FORCE = 7  # 3: contact force on the tibia, N
MISC_CONTACT_MOMENT = 10  # 3: contact moment, N.m
N_MISC = 13


@njit
def record_face(out_con, ci, fn, px, py, pz, area, pressure):
    """Add one loaded face to compartment ci's record (a (2, >= 7) array of the CON_* columns): normal force fn (N) at
    the tibia-frame point p (m) on the surface, its area (m2) and pressure (Pa)."""
    out_con[ci, CON_FORCE] += fn
    out_con[ci, CON_COP_X] += fn * px
    out_con[ci, CON_COP_Y] += fn * py
    out_con[ci, CON_COP_Z] += fn * pz
    out_con[ci, CON_AREA] += area
    out_con[ci, CON_PEAK] = max(out_con[ci, CON_PEAK], pressure)
    out_con[ci, CON_FACES] += 1.0
