"""KneeModel3 FMU slave: the FMI 3.0 (pythonfmu3) face of the FMI 2.0 adapter in ``knee_slave.py``.

One contract, one adapter: each instance holds a :class:`knee_slave.KneeModel`
(the FMI 2.0 slave's Python object, which owns the parameters, the inputs, the
:class:`knee_fmu.solve.state.KneeState` and the status rules) and mirrors its
variables here, in the same order (so the same value references), with the
same names, causalities, variabilities and descriptions. ``build_fmu.py`` then
writes units and min/max from the same ``variable_metadata()``. The two FMUs
therefore cannot drift apart: a variable added to the FMI 2.0 contract appears
in both, and every step is the same call into the same KneeState.

Type mapping: FMI 2.0 Real -> Float64, Integer -> Int32, Boolean -> Boolean,
String -> String. Reads and writes go through the FMI 2.0 object's public
``get_real``/``set_real``/... (what pythonfmu's own wrapper calls); its log
messages are forwarded with their status and category.

Statuses by meaning (``do_step`` returns an ``Fmi3StepResult``):

* bad input or no plausible equilibrium: ``fmi3Discard`` with the adapter's
  message; the outputs keep the last accepted step;
* an internal error or a life-cycle misuse in doStep: ``fmi3Error`` with the
  adapter's message (the traceback for an internal error); no step until reset;
* misuse outside doStep (setting an output or a fixed parameter after
  initialization, bad parameters at exitInitializationMode): the adapter
  raises, and pythonfmu 3 (0.3.x) reports every Python exception outside
  doStep as ``fmi3Fatal``; the message is logged first.

FMU state: ``fmi3Get/SetFMUState`` and ``fmi3Serialize/DeserializeFMUState``
use the FMI 2.0 object's JSON-safe snapshot (pythonfmu3 serializes it as JSON).
"""

from __future__ import annotations

import json
from importlib import import_module

from pythonfmu3 import (
    Boolean,
    DefaultExperiment,
    Float64,
    Fmi3Causality,
    Fmi3Initial,
    Fmi3Slave,
    Fmi3Status,
    Fmi3StepResult,
    Fmi3Variability,
    Int32,
    String,
)
from pythonfmu3.logmsg import LogMsg

slave2 = import_module(".knee_slave", __package__)  # the FMI 2.0 adapter of the same (bundled) package

#: model options build_fmu.py passes to pythonfmu3's builder
BUILD_OPTIONS = {"canGetAndSetFMUState": True, "canSerializeFMUState": True, "canHandleVariableCommunicationStepSize": True}

# FMI 2.0 variable class name -> (FMI 3.0 class, getter name, setter name on the FMI 2.0 object)
_TYPES = {
    "Real": (Float64, "get_real", "set_real"),
    "Integer": (Int32, "get_integer", "set_integer"),
    "Boolean": (Boolean, "get_boolean", "set_boolean"),
    "String": (String, "get_string", "set_string"),
}
_STATUS = {int(s): s for s in Fmi3Status}
TIME = "time"  # the independent variable


def _enum(enum_cls, value):
    return None if value is None else enum_cls[value.name]


class KneeModel3(Fmi3Slave):
    """Discrete-element right knee (6-dof tibiofemoral, 1-dof patellofemoral), quasi-static; FMI 3.0."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        inner_cls = slave2.KneeModel
        self.author = inner_cls.author
        self.description = inner_cls.description
        self.license = inner_cls.license
        self.version = inner_cls.version
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=1e-3)
        self._inner = inner_cls(instance_name=self.instance_name, resources=self.resources, visible=self.visible)
        self._forward_logs()
        self._kind = {}  # value reference -> FMI 2.0 type name
        for vr, var in self._inner.vars.items():
            kind = type(var).__name__
            cls3, get, _ = _TYPES[kind]
            self.register_variable(cls3(
                var.name, causality=_enum(Fmi3Causality, var.causality),
                variability=_enum(Fmi3Variability, var.variability), initial=_enum(Fmi3Initial, var.initial),
                description=var.description,
                getter=lambda vr=vr, get=get: self._call(get, [vr])[0],
                setter=lambda v, vr=vr, kind=kind: self._set(kind, [vr], [v])), nested=False)
            if self.vars[len(self.vars) - 1].value_reference != vr:
                raise RuntimeError(f"{var.name}: FMI 3.0 value reference differs from the FMI 2.0 one ({vr})")
            self._kind[vr] = kind
        # FMI 3.0 requires exactly one independent variable; registered last, so the contract's value references
        # stay those of the FMI 2.0 FMU
        self._time_vr = len(self.vars)
        self.register_variable(Float64(
            TIME, causality=Fmi3Causality.independent, variability=Fmi3Variability.continuous,
            description="simulation time (end of the last accepted communication step)",
            getter=self._current_time, setter=lambda v: self._refuse_time(v)), nested=False)

    @classmethod
    def variable_metadata(cls) -> dict:
        """Units and min/max per variable name: the FMI 2.0 contract's (build_fmu.py)."""
        meta = slave2.KneeModel.variable_metadata()
        meta[TIME] = {"unit": "s"}
        return meta

    def _current_time(self):
        """s, the FMI 2.0 object's time (end of the last accepted step; 0 before initialization)."""
        t = self._inner._get_fmu_state()["time"]
        return 0.0 if t is None else float(t)

    def _refuse_time(self, value):
        message = f"{TIME} = {value!r}: the independent variable cannot be set"
        self.log(message, Fmi3Status.error)
        raise slave2.KneeFmuError(message)

    # ------------------------------------------------------------------ plumbing
    def _forward_logs(self):
        queue = self._inner.log_queue
        for m in queue:
            self.log_queue.append(LogMsg(_STATUS.get(int(m.status), Fmi3Status.error), m.category, m.msg, False))
        queue.clear()

    def _call(self, method, *args):
        try:
            return getattr(self._inner, method)(*args)
        finally:
            self._forward_logs()

    def _check(self, vrs, kind):
        for vr in vrs:
            if self._kind.get(vr) != kind:
                raise TypeError(f"valueReference {vr} is not a {_TYPES[kind][0].__name__} variable of KneeModel3")

    def _get(self, kind, vrs):
        self._check(vrs, kind)
        return self._call(_TYPES[kind][1], list(vrs))

    def _set(self, kind, vrs, values):
        self._check(vrs, kind)
        self._call(_TYPES[kind][2], list(vrs), list(values))

    # ------------------------------------------------------------------ variable access
    def get_float64(self, vrs):
        if self._time_vr in vrs:
            return [self._current_time() if vr == self._time_vr else self.get_float64([vr])[0] for vr in vrs]
        return [float(v) for v in self._get("Real", vrs)]

    def get_int32(self, vrs):
        return [int(v) for v in self._get("Integer", vrs)]

    def get_boolean(self, vrs):
        return [bool(v) for v in self._get("Boolean", vrs)]

    def get_string(self, vrs):
        return [str(v) for v in self._get("String", vrs)]

    def set_float64(self, vrs, values):
        if self._time_vr in vrs:
            self._refuse_time(values[list(vrs).index(self._time_vr)])
        self._set("Real", vrs, values)

    def set_int32(self, vrs, values):
        self._set("Integer", vrs, values)

    def set_boolean(self, vrs, values):
        self._set("Boolean", vrs, values)

    def set_string(self, vrs, values):
        self._set("String", vrs, values)

    # ------------------------------------------------------------------ FMI calls
    def setup_experiment(self, start_time):
        self._call("setup_experiment", start_time, None, None)

    def enter_initialization_mode(self):
        self._call("enter_initialization_mode")

    def exit_initialization_mode(self):
        self._call("exit_initialization_mode")

    def do_step(self, current_time, step_size):
        """fmi3DoStep: OK, Discard (bad input / no equilibrium) or Error (internal error, misuse)."""
        try:
            accepted = self._inner.do_step(current_time, step_size)
        except Exception:  # the adapter has logged the message (and the traceback of an internal error)
            self._forward_logs()
            return Fmi3StepResult(status=Fmi3Status.error)
        self._forward_logs()
        return Fmi3StepResult(status=Fmi3Status.ok if accepted else Fmi3Status.discard)

    def terminate(self):
        self._call("terminate")

    def _get_fmu_state(self):
        # pythonfmu3 serializes states itself (JSON): hand it the FMI 2.0 adapter's JSON-safe form
        return json.loads(self._inner._fmu_state_to_bytes(self._call("_get_fmu_state")))

    def _set_fmu_state(self, state):
        self._call("_set_fmu_state", state)
