"""The model file's schema: the tables and keys a model file may hold, the allowed values of its kinds, the ranges of the
parameters a model may be given, and the reader that checks each field against its range, collecting every problem (the
field, its value as written and the allowed range) before one :class:`ModelValidationError`."""

from __future__ import annotations

import math

import numpy as np

#: accepted (min, max) of the parameters KneeModel.with_overrides takes (kg, N/m3, N/strain, m)
PARAMETER_LIMITS = {"body_mass": (1.0, 500.0), "cartilage_stiffness": (1e8, 1e14),
                    "stiffness": (0.0, 1e6), "slack_length": (1e-3, 0.5)}


class ModelValidationError(ValueError):
    """A model file failed validation; ``problems`` lists every issue found."""

    def __init__(self, source, problems):
        self.source = str(source)
        self.problems = list(problems)
        lines = "\n  - ".join(self.problems)
        super().__init__(f"invalid knee model {self.source}:\n  - {lines}")


def shown(value) -> str:
    """A value as a user writes it in a TOML file: ``nan``, ``1.5``, ``[100, -10]``, ``"text"`` (never ``np.float64(nan)``)."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(shown(v) for v in value) + "]"
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))           # nan, inf, -5.0, 1e-05: as TOML writes them
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {shown(v)}" for k, v in value.items()) + "}"
    return repr(value)


#: the allowed values of tibia_surface.kind (Packed.surf_kind is the index)
TIBIA_SURFACES = ("planes", "height_field")
#: the allowed values of meniscus.kind (Packed.men_on is the index)
MENISCUS_KINDS = ("none", "rim", "mobile")

#: [meniscus.<compartment>] keys: (name, lo, hi, unit); SI units, angles in degrees where the key ends in _deg
MENISCUS_KEYS = (("inner_radius", 0.002, 0.03, "m"), ("inner_radius_ml", 0.002, 0.03, "m"), ("slope_deg", 1.0, 60.0, "deg"),
                 ("height", 0.001, 0.012, "m"), ("transition", 2e-4, 0.005, "m"))


class Reader:
    """Collects every problem of a model file instead of stopping at the first."""

    def __init__(self, source):
        self.source = source
        self.problems = []

    def get(self, table, key, path, kind=float, lo=None, hi=None, unit="", default=None, length=None):
        if key not in table:
            if default is not None:
                return default
            self.problems.append(f"{path}.{key}: missing")
            return None
        value = raw = table[key]
        where = f"{path}.{key}"
        if kind is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                self.problems.append(f"{where} = {shown(value)}: must be a finite number" + (f" in {unit}" if unit else ""))
                return None
            value = float(value)
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                self.problems.append(f"{where} = {shown(raw)}: must be in [{lo:g}, {hi:g}]" + (f" {unit}" if unit else ""))
                return None
            return value
        if kind is list:
            ok = isinstance(value, list) and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            if not ok or (length is not None and len(value) != length):
                n = f"{length} " if length is not None else ""
                self.problems.append(f"{where} = {shown(value)}: must be a list of {n}finite numbers" + (f" ({unit})" if unit else ""))
                return None
            arr = np.array(value, dtype=float)
            if (lo is not None and arr.min() < lo) or (hi is not None and arr.max() > hi):
                self.problems.append(f"{where} = {shown(value)}: entries must be in [{lo:g}, {hi:g}]" + (f" {unit}" if unit else ""))
                return None
            return arr
        if kind is str:
            if not isinstance(value, str):
                self.problems.append(f"{where} = {shown(value)}: must be a string")
                return None
            return value
        raise TypeError(kind)

    def table(self, data, key, path=""):
        value = data.get(key)
        if not isinstance(value, dict):
            self.problems.append(f"{path}{key}: missing table")
            return {}
        return value

# top-level tables of a model file (a misspelt one, e.g. [menisucs], is refused rather than silently ignored)
MODEL_TABLES = frozenset({"model", "frames", "femur_surface", "tibial_plateaus", "tibia_surface", "contact", "meniscus",
                          "wrap_sphere", "ligament_defaults", "ligament", "patella", "quadriceps"})


#: every key a model file may hold, per table (``[]``: an array of tables); a key not listed is refused and named with
#: the nearest valid name (a misspelt ``stifness`` would otherwise be ignored and its default used silently)
_CONDYLE_KEYS = ("centre", "sagittal_radius_distal", "sagittal_radius_slope", "frontal_radius", "phi_range_deg", "half_width")
_RIM_KEYS = tuple(k for k, *_ in MENISCUS_KEYS) + ("stiffness", "centre_offset", "travel_per_90deg", "horn_stiffness", "horn_slack")
MODEL_KEYS = {
    "model": ("name", "body_mass", "flexion_range_deg", "side"),
    "frames": ("knee_centre",),
    "femur_surface": ("source", "mesh_edge", "stl_origin", "medial", "lateral"),
    "femur_surface.medial": _CONDYLE_KEYS, "femur_surface.lateral": _CONDYLE_KEYS,
    "tibial_plateaus": ("gap", "medial", "lateral"),
    "tibial_plateaus.medial": ("posterior_slope_deg", "side_slope_deg"),
    "tibial_plateaus.lateral": ("posterior_slope_deg", "side_slope_deg"),
    "tibia_surface": ("kind", "source", "gap", "extend"),
    "contact": ("cartilage_stiffness",),
    "meniscus": ("kind", "stiffness", "medial", "lateral"),
    "meniscus.medial": _RIM_KEYS, "meniscus.lateral": _RIM_KEYS,
    "wrap_sphere[]": ("name", "body", "centre", "radius"),
    "ligament_defaults": ("transition_strain",),
    "ligament[]": ("name", "origin", "insertion", "stiffness", "transition_strain", "slack_length", "reference_strain", "wrap"),
    "ligament[].origin": ("body", "point"), "ligament[].insertion": ("body", "point"),
    "patella": ("path_centre", "path_radius", "tilt_ratio", "lateral", "position_range"),
    "quadriceps": ("patella_point", "femur_point", "tone"),
}


def nearest(name, valid):
    import difflib

    near = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    return f"did you mean {near[0]!r}?" if near else f"valid keys: {', '.join(valid)}"


def unknown_key_problems(data) -> list:
    """One problem per key of ``data`` (a parsed model file) that :data:`MODEL_KEYS` does not list, with the nearest valid
    name; table paths as a user reads them (``ligament[3] (pACL).stifness``)."""
    problems = []

    def walk(table, schema_path, shown_path):
        valid = MODEL_KEYS.get(schema_path)
        if valid is None or not isinstance(table, dict):
            return
        for key, value in table.items():
            if key not in valid:
                problems.append(f"{shown_path}.{key}: unknown key; {nearest(key, valid)}")
                continue
            sub = f"{schema_path}.{key}"
            if isinstance(value, dict):
                walk(value, sub, f"{shown_path}.{key}")
            elif isinstance(value, list) and f"{sub}[]" in MODEL_KEYS:
                pass

    for top, value in data.items():
        if top not in MODEL_TABLES:
            continue
        if isinstance(value, list) and f"{top}[]" in MODEL_KEYS:
            for i, item in enumerate(value):
                label = f"{top}[{i}]" + (f" ({item['name']})" if isinstance(item, dict) and isinstance(item.get("name"), str) else "")
                walk(item, f"{top}[]", label)
        else:
            walk(value, top, top)
    return problems


#: flexion (deg) the validation battery solves at: passive flexion from 0 and the laxity tests up to 90 deg
BATTERY_FLEXION_DEG = (0.0, 90.0)


def check_battery_range(model):
    """Raise ModelValidationError unless the model's flexion range covers the battery's (:data:`BATTERY_FLEXION_DEG`)."""
    lo, hi = (float(np.degrees(v)) for v in model.flexion_range)
    need_lo, need_hi = BATTERY_FLEXION_DEG
    if lo > need_lo + 1e-9 or hi < need_hi - 1e-9:
        raise ModelValidationError(model.source, [
            f"model.flexion_range_deg = [{lo:.6g}, {hi:.6g}]: the validation battery solves from {need_lo:g} to "
            f"{need_hi:g} deg (passive flexion, laxity tests at 0, 15, ..., 90 deg); widen the range to cover "
            f"[{need_lo:g}, {need_hi:g}] to run validate, calibrate or sensitivity"])
