"""Benchmark of KneeModel.fmu through fmpy: seconds per doStep and per get/set FMU state.

    from knee_fmu.fmu.bench_fmu import bench_fmu
    bench_fmu()            # {"fmu_do_step": 2.1e-4, "fmu_get_set_state": 3e-5, ...}

One step = ``setReal`` of the inputs that change (flexion, quadriceps force),
``doStep`` at 1 ms, ``getReal`` of every Real output: what a master does per
communication step. The sweep is smooth (flexion 5-60 deg, raised cosine), so
each solve is warm-started close to its solution.

Floor and ratio: ``trivial_do_step`` is the same setReal + doStep + getReal on a trivial pythonfmu FMU
(two inputs, one output, nothing computed, pythonfmu's own wrapper) stepped alongside the knee FMU in
the same loop, so ``ratio_knee_to_trivial_do_step`` compares them under the same load. Nothing else
runs in that loop: the same solve through the Python API stepped in it (as before) evicts the FMU's
arrays from the caches; ``fmu_do_step_solve`` (KneeState.step_solution, the Python API) has a loop of
its own.

Per-layer split of the knee step (medians, seconds; they add up to ``fmu_do_step``), the in-process
layers timed in a loop of their own over the same sweep (class ``_Layers``):
``layer_wrapper_ctypes`` fmpy's ctypes calls and the pythonfmu wrapper (fmu_do_step minus the same
set_real + do_step + get_real on a KneeModel slave in a fresh process); ``layer_python_slave`` the Python
of the slave around its compiled call, plus the cold-cache cost of a new step's compiled call (the later layers
are reruns on warm processor caches; see ``_Layers``); ``layer_knee_state`` the compiled warm step's own work around the
solve (input and plausibility checks, predictor, history) with its call from Python
(``layer_compiled_step_call``); ``layer_compiled_solve`` the compiled Newton and ``layer_output_writing``
``outputs.fill_outputs``, both timed inside compiled code. The split is of medians: the layers add up to
``fmu_do_step`` except for ``layer_knee_state``, the difference of two medians (about +-1 us).

Start-up (``bench_start``): seconds from ``fmi2Instantiate`` to the end of
``fmi2ExitInitializationMode`` of the first instance in a fresh process, each
run in its own subprocess with its own fresh extraction folder (as every host
does). ``fmu_start_cold``: the numba kernel cache (``knee_fmu/core/jit.py``) empty
and the kernels shipped in the FMU ignored, so the kernels compile;
``fmu_start_warm``: the median of further fresh processes using the cache the
cold run filled (what every process after ``build_fmu.py``, which warms the
cache, sees); ``fmu_start_seeded``: an empty cache filled from the kernels
shipped in the FMU (the first process on a new machine with the same CPU).
The runs use private cache folders, not the user's. The outputs after initialization and 20
steps are compared between the runs and with a run with the cache off:
``fmu_start_identical`` is True when they are bit-identical.
"""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ..core.jit import njit
from ..mechanics import newton as _newton
from ..model.loader import load_model
from ..solve.outputs import fill_outputs
from ..solve.state import C_BODY_WEIGHT, C_CENTRE, C_MAXIT, C_MOMENT_WEIGHT, C_MTOL, C_STEP_LIMIT, C_TOL, KneeState

ROOT = Path(__file__).resolve().parents[2]
STEP = 1e-3  # s, communication step

# the floor of a pythonfmu FMU step: two Real inputs, one output, nothing computed (built like the knee FMU)
_TRIVIAL_SLAVE = '''
from pythonfmu import Fmi2Causality, Fmi2Slave, Real


class TrivialSlave(Fmi2Slave):
    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.a = 0.0
        self.b = 0.0
        self.y = 0.0
        self.register_variable(Real("a", causality=Fmi2Causality.input))
        self.register_variable(Real("b", causality=Fmi2Causality.input))
        self.register_variable(Real("y", causality=Fmi2Causality.output))

    def do_step(self, current_time, step_size):
        self.y = self.a + self.b
        return True
'''


def _build_trivial_fmu(workdir: Path) -> Path:
    """TrivialSlave.fmu built by pythonfmu's builder into workdir/trivial (in a fresh process: after an FMU
    ran in this one, ``pythonfmu`` may be the FMU's bundled copy, which has no binaries to pack)."""
    workdir = workdir / "trivial"
    workdir.mkdir(exist_ok=True)
    src = workdir / "trivial_slave.py"
    src.write_text(_TRIVIAL_SLAVE, encoding="utf-8")
    subprocess.run([sys.executable, "-c", "import sys; from pythonfmu import FmuBuilder; "
                    "FmuBuilder.build_FMU(sys.argv[1], dest=sys.argv[2])", str(src), str(workdir)],
                   check=True, capture_output=True, text=True, cwd=str(workdir))
    return workdir / "TrivialSlave.fmu"


def _open(fmu_file: Path, workdir: Path, name: str):
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu_file))
    unzipdir = extract(str(fmu_file), unzipdir=str(workdir / f"unzipped_{name}"))
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    return md, fmu


@njit
def _solve_fill(ctx, q0, quad_force, mode):
    """Bench only, in a warm step's context (state.warm_stepper): mode 0 returns at once, 1 runs the compiled
    Newton from q0 as the warm step runs it (its chord steps), 2 also writes the outputs (as state.warm_step does after
    its checks)."""
    if mode == 0:
        return 0
    c = ctx.c
    q, r, it, _, lig, con, misc = _newton.newton(ctx.m, ctx.d, q0, quad_force, ctx.u[8:11].copy(), ctx.u[11:14].copy(), c[C_TOL], c[C_MTOL],
                                                 int(c[C_MAXIT]), c[C_STEP_LIMIT:C_STEP_LIMIT + 6].copy(), c[C_MOMENT_WEIGHT],
                                                 _newton.MAX_CHORD_STEPS)
    if mode == 2:
        fill_outputs(ctx.out, ctx.dest, q, r, lig, con, misc, c[C_CENTRE:C_CENTRE + 3].copy(), c[C_BODY_WEIGHT], ctx.pt,
                     ctx.u[0:3].copy(), ctx.u[3:6].copy())
    return it


def _restore(data, saved):
    """Copy the saved arrays back into the kernel data (mechanics.data.Data), in place."""
    for a, b in zip(data, saved):
        a[...] = b


class _Layers:
    """The knee step in this process, layer by layer, over the FMU's sweep (seconds per step, medians).

    Per step: ``slave`` KneeModel.set_real + do_step + get_real (the whole Python slave with its compiled
    call); then, from the history the step started from, ``kernel`` the compiled warm step again
    (state.warm_stepper: predictor, input and plausibility checks, Newton, outputs, with its call overhead);
    through the same compiled context (:func:`_solve_fill`), each from the candidate caches as the step found them,
    ``solve`` the compiled Newton from the predicted start and ``outputs`` outputs.fill_outputs (differences of calls
    with the same overhead),
    ``solve_outputs_call`` both with their call; ``call`` the compiled warm step returning at once (its call
    overhead: argument unboxing).

    The reruns start from the step's history and candidate caches (mechanics.data.Data, restored) but find the
    processor's caches warm: on the default model a rerun takes about 65 us where the step's own compiled call takes
    77 us (600-step sweep, this machine), so ``layer_python_slave`` (slave minus kernel) holds that cold-cache cost
    of a new step beside the slave's few microseconds of Python.
    """

    def __init__(self, model, first, model_file=None):
        from ..model.packed import pack
        from .knee_slave import REAL_OUTPUTS, KneeModel

        self.slave = slave = KneeModel(instance_name="layers")
        vr = slave._vr
        if model_file:
            slave.set_string([vr["model_file"]], [str(model_file)])
        self.in_vrs = (vr["knee.flexion"], vr["quadriceps.force"])
        self.out_vrs = tuple([vr[r[0]] for r in REAL_OUTPUTS] + [vr["solver.residual"]])
        slave.setup_experiment(0.0)
        slave.enter_initialization_mode()
        slave.set_real(list(self.in_vrs), list(first))
        slave.exit_initialization_mode()
        self.model, self.m = slave._model, pack(slave._model)
        self.times = {"slave": [], "kernel": [], "solve": [], "outputs": [], "solve_outputs_call": [], "call": []}
        self.fast_steps = 0

    def step(self, k, flexion, quad):
        from ..solve.state import H_HAS_Q

        slave, times = self.slave, self.times
        state = slave._state
        before = state.history.copy()
        data = state.data(self.model) if slave._model is self.model else None
        data_before = [a.copy() for a in data] if data is not None else None
        start = state.predicted_start(STEP)
        t0 = time.perf_counter()
        slave.set_real(self.in_vrs, [flexion, quad])
        slave.do_step(k * STEP, STEP)
        slave.get_real(self.out_vrs)
        t1 = time.perf_counter()
        times["slave"].append(t1 - t0)
        if slave._fast is None or state.last_path != "warm" or slave._state is not state:
            return
        fn, args = slave._fast
        after = state.history.copy()
        state.history[:] = before
        if data_before is not None:   # the candidate caches as the step found them (a rerun would reuse the step's)
            data_after = [a.copy() for a in data]
            _restore(data, data_before)
        t0 = time.perf_counter()
        it = fn(STEP, *args)
        t1 = time.perf_counter()
        if it < 0 or not np.array_equal(state.history, after):
            state.history[:] = after
            return      # the step took the Python path
        self.fast_steps += 1
        times["kernel"].append(t1 - t0)
        start[0] = flexion
        quad_force = max(float(quad), self.model.quadriceps_tone)
        # the solve and the outputs alone, through the same context (the same call overhead each), each from the
        # candidate caches as the step found them: from the step's own caches a solve would skip the step's rescans
        timed = []
        for mode in (0, 1, 2):
            if data_before is not None:
                _restore(data, data_before)
            t0 = time.perf_counter()
            _solve_fill(args[0], start, quad_force, mode)
            timed.append(time.perf_counter() - t0)
        state.history[H_HAS_Q] = 0.0      # the warm step returns at once: no continuation
        t0 = time.perf_counter()
        fn(STEP, *args)
        t1 = time.perf_counter()
        state.history[:] = after
        if data_before is not None:
            _restore(data, data_after)
        times["solve"].append(timed[1] - timed[0])
        times["outputs"].append(timed[2] - timed[1])
        times["solve_outputs_call"].append(timed[2])
        times["call"].append(t1 - t0)

    def medians(self):
        return {k: statistics.median(v) for k, v in self.times.items() if v}


class _Trivial:
    """The trivial FMU, stepped alongside the knee FMU: setReal(2) + doStep + getReal(1) per step."""

    def __init__(self, fmu_file: Path, workdir: Path):
        md, self.fmu = _open(fmu_file, workdir, "trivial")
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.ins, self.outs = [vr["a"], vr["b"]], [vr["y"]]
        self.fmu.instantiate(loggingOn=False)
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.times = []

    def step(self, k):
        fmu = self.fmu
        t0 = time.perf_counter()
        fmu.setReal(self.ins, [float(k), 1.0])
        fmu.doStep(currentCommunicationPoint=k * STEP, communicationStepSize=STEP)
        fmu.getReal(self.outs)
        self.times.append(time.perf_counter() - t0)

    def close(self):
        self.fmu.terminate()
        self.fmu.freeInstance()


class _RawStep:
    """setReal + doStep + getReal through fmpy's raw ctypes functions on preallocated buffers (status checked)."""

    def __init__(self, fmu, in_vrs, out_vrs):
        import ctypes

        fns = fmu._functions
        self.set, self.do, self.get, self.comp = fns["fmi2SetReal"], fns["fmi2DoStep"], fns["fmi2GetReal"], fmu.component
        self.in_vrs, self.n_in = (ctypes.c_uint * len(in_vrs))(*in_vrs), len(in_vrs)
        self.out_vrs, self.n_out = (ctypes.c_uint * len(out_vrs))(*out_vrs), len(out_vrs)
        self.ins, self.outs = (ctypes.c_double * len(in_vrs))(), (ctypes.c_double * len(out_vrs))()
        self.view = np.ctypeslib.as_array(self.outs)

    def step(self, values, t):
        ins = self.ins
        for i, v in enumerate(values):
            ins[i] = v
        status = self.set(self.comp, self.in_vrs, self.n_in, ins)
        status = max(status, self.do(self.comp, t, STEP, 1))
        status = max(status, self.get(self.comp, self.out_vrs, self.n_out, self.outs))
        if status > 1:
            raise RuntimeError(f"raw FMI step at t = {t} s: status {status}")
        return self.view


def _sweep(n_steps: int):
    """(flexion rad, quadriceps N) per step: a smooth raised-cosine flexion sweep."""
    lo, hi = 5.0 * math.pi / 180.0, 60.0 * math.pi / 180.0
    period = n_steps * STEP
    for k in range(n_steps):
        t = (k + 1) * STEP
        s = 0.5 - 0.5 * math.cos(2.0 * math.pi * t / period)
        yield lo + (hi - lo) * s, 100.0 + 200.0 * s


def _in_process_main(n_steps: int, model_file=None) -> dict:
    """The knee step's in-process layers (:class:`_Layers`) and the Python API's step over the sweep (run in a fresh
    process); model_file: the knee model TOML (None: the default model)."""
    model = load_model(model_file)
    sweep = list(_sweep(n_steps))
    state = KneeState()   # the FMU's continuation and warm-start policy, through the Python API
    state.step_solution(model, (sweep[0][0], 100.0), 0.0)
    api = []
    for flexion, quad in sweep:
        t0 = time.perf_counter()
        state.step_solution(model, (flexion, quad), STEP)
        api.append(time.perf_counter() - t0)
    layer = _Layers(model, (sweep[0][0], 100.0), model_file)
    for k, (flexion, quad) in enumerate(sweep):
        layer.step(k, flexion, quad)
    return {"layers": layer.medians(), "api_step": statistics.median(api), "compiled_step_fraction": layer.fast_steps / n_steps}


def _in_process(n_steps: int, model_file=None) -> dict:
    arg = repr(None if model_file is None else str(model_file))
    code = f"import json; from knee_fmu.fmu.bench_fmu import _in_process_main; print(json.dumps(_in_process_main({int(n_steps)}, {arg})))"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(ROOT))
    if proc.returncode != 0:
        raise RuntimeError(f"the in-process layers run failed (exit status {proc.returncode}): {proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _find_or_build_fmu(fmu_path, workdir: Path) -> Path:
    if fmu_path is not None:
        return Path(fmu_path).resolve()   # the start-up runs are in another working directory
    from .build import build  # the FMU build of this package (knee_fmu.fmu.build; build_fmu.py wraps it)

    return build(workdir, only=["KneeModel"], quiet=True)[0]


# one fresh host process: extract, instantiate + initialize (timed), 20 steps; prints JSON and skips finalization
_START_SCRIPT = r"""
import json, os, shutil, sys, tempfile, time
t_import = time.perf_counter()
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
path = sys.argv[1]
md = read_model_description(path)
unzip = extract(path, unzipdir=tempfile.mkdtemp(prefix="start_"))
vr = {v.name: v.valueReference for v in md.modelVariables}
outs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier, instanceName="start")
t0, c0 = time.perf_counter(), time.process_time()
s.instantiate(loggingOn=False)
s.setupExperiment(startTime=0.0)
s.enterInitializationMode()
s.setReal([vr["knee.flexion"], vr["quadriceps.force"]], [0.2, 100.0])
s.exitInitializationMode()
t1, c1 = time.perf_counter(), time.process_time()
values = [s.getReal(outs)]
for k in range(20):
    s.setReal([vr["knee.flexion"], vr["quadriceps.force"]], [0.2 + 0.02 * (k + 1), 100.0 + 10.0 * k])
    s.doStep(currentCommunicationPoint=k * 1e-3, communicationStepSize=1e-3)
    values.append(s.getReal(outs))
t2 = time.perf_counter()
s.terminate()
s.freeInstance()
# numba's cache statistics of the bundled package's kernels (loaded from the disk cache / compiled here)
package = json.load(open(os.path.join(unzip, "resources", "fmu_bundle.json")))["package"]
from numba.core.dispatcher import Dispatcher
kernels = {id(v): v for name, mod in list(sys.modules.items()) if name == package or name.startswith(package + ".")
           for v in list(vars(mod).values()) if isinstance(v, Dispatcher)}
hits = sum(sum(k.stats.cache_hits.values()) for k in kernels.values())
misses = sum(sum(k.stats.cache_misses.values()) for k in kernels.values())
print(json.dumps({"start": t1 - t0, "start_cpu": c1 - c0, "steps": t2 - t1, "fmpy_import_extract": t0 - t_import,
                  "cache_hits": hits, "cache_misses": misses, "kernels": len(kernels),
                  "values": [[float(x).hex() for x in row] for row in values], "unzip": str(unzip)}))
sys.stdout.flush()
shutil.rmtree(unzip, ignore_errors=True)
os._exit(0)
"""


def start_once(fmu_path: str | Path, cache_dir: str | Path | None = None, cache: bool = True, seed: bool = True,
               timeout: float = 900.0) -> dict:
    """One fresh process: seconds of instantiate + initialize of the first instance, and its outputs.

    Args:
        fmu_path: KneeModel.fmu.
        cache_dir: knee_fmu kernel cache root for this run (``KNEE_FMU_CACHE_DIR``); None = the user's.
        cache: False runs with the kernel cache off (``KNEE_FMU_NUMBA_CACHE=0``).
        seed: False ignores the kernels shipped in the FMU (``KNEE_FMU_CACHE_SEED=0``).

    Returns:
        dict: ``start`` (s, wall clock), ``start_cpu`` (s of CPU time of the process: less sensitive to a busy
        machine), ``steps`` (s, 20 steps), ``fmpy_import_extract`` (s), ``values`` (outputs after
        initialization and each step, float.hex strings), ``cache_hits`` / ``cache_misses`` (numba's counts over
        the bundled package's kernels: loaded from the disk cache / compiled in this process), ``kernels``,
        ``unzip`` (the fresh extraction folder, removed at exit).
    """
    env = dict(os.environ)
    if cache_dir is not None:
        env["KNEE_FMU_CACHE_DIR"] = str(cache_dir)
    if not cache:
        env["KNEE_FMU_NUMBA_CACHE"] = "0"
    if not seed:
        env["KNEE_FMU_CACHE_SEED"] = "0"
    proc = subprocess.run([sys.executable, "-c", _START_SCRIPT, str(Path(fmu_path).resolve())], capture_output=True, text=True,
                          env=env, timeout=timeout, cwd=tempfile.gettempdir())
    lines = proc.stdout.strip().splitlines()
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"start-up run of {fmu_path} failed (exit status {proc.returncode}): {proc.stderr[-3000:]}")
    return json.loads(lines[-1])


def bench_start(fmu_path: str | Path | None = None, n_warm: int = 3, check_uncached: bool = True) -> dict:
    """Start-up of the first instance in fresh processes; seconds.

    One cold run (empty private cache, shipped kernels ignored: the kernels compile), ``n_warm`` warm runs
    (the cache the cold run filled), one seeded run (another empty cache, the kernels shipped in the FMU
    allowed: the first process on a machine where numba accepts them).

    Returns:
        dict: ``fmu_start_cold``, ``fmu_start_warm`` (median), ``fmu_start_warm_runs`` (list),
        ``fmu_start_seeded``, ``fmu_start_cpu_cold`` / ``fmu_start_cpu_warm`` (CPU seconds),
        ``fmu_start_identical`` (outputs bit-identical across all runs and, with ``check_uncached``,
        a run with the cache off).
    """
    with tempfile.TemporaryDirectory(prefix="bench_start_") as tmp:
        fmu_file = _find_or_build_fmu(fmu_path, Path(tmp))
        cache = Path(tmp) / "cache"
        cold = start_once(fmu_file, cache, seed=False)
        warm = [start_once(fmu_file, cache) for _ in range(n_warm)]
        seeded = start_once(fmu_file, Path(tmp) / "seeded")
        runs = [cold, seeded] + warm + ([start_once(fmu_file, cache, cache=False)] if check_uncached else [])
    return {
        "fmu_start_cold": cold["start"],
        "fmu_start_seeded": seeded["start"],
        "fmu_start_warm": statistics.median(r["start"] for r in warm),
        "fmu_start_warm_runs": [r["start"] for r in warm],
        "fmu_start_cpu_cold": cold["start_cpu"],
        "fmu_start_cpu_warm": statistics.median(r["start_cpu"] for r in warm),
        "fmu_start_identical": all(r["values"] == cold["values"] for r in runs),
    }


# Longer than 80 lines: the measured loops must run on one FMU instance in this order (the trivial FMU stepped in the
# same loop, so the ratio is under the same load); the layers run apart in _in_process, the start-up in bench_start.
def bench_fmu(fmu_path: str | Path | None = None, n_steps: int = 300, n_state: int = 200, include_start: bool = True,
              model_file: str | Path | None = None) -> dict:
    """Median seconds per doStep (with its setReal/getReal) and per getFMUstate+setFMUstate, the trivial FMU's step
    in the same loop and the ratio, and the per-layer split of the knee step.

    Args:
        fmu_path: KneeModel.fmu to measure; None = build one with build_fmu.py into a temp folder.
        n_steps: communication steps of the sweep (1 ms each).
        n_state: getFMUstate/setFMUstate pairs.
        include_start: also the start-up figures of :func:`bench_start` (one cold process, about 20-40 s).
        model_file: the knee model TOML the FMU loads (its ``model_file`` parameter; None: the FMU's default model).

    Returns:
        dict of seconds: ``fmu_do_step`` (median per step: setReal of 2 inputs, doStep, getReal of every Real
        output), ``trivial_do_step`` (the trivial FMU's setReal + doStep + getReal, stepped in the same loop),
        ``ratio_knee_to_trivial_do_step``; the same three with raw ctypes calls on preallocated buffers as
        knee_fmu.cosim's master makes them (``*_raw``: the steps continue the sweep's time);
        ``fmu_get_set_state`` (median per getFMUstate+setFMUstate pair),
        ``fmu_get_state``, ``fmu_set_state``, ``fmu_set_get_real`` (the setReal+getReal calls alone);
        ``fmu_do_step_solve`` (median of the same steps through the Python API, KneeState.step_solution, in a
        loop of their own) and ``fmu_do_step_overhead`` (fmu_do_step minus it); the layers (``layer_*``, see
        the module docstring); ``n_steps``; with ``include_start`` the start-up figures of :func:`bench_start`.
    """
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    with tempfile.TemporaryDirectory(prefix="bench_fmu_") as tmp:
        fmu_file = _find_or_build_fmu(fmu_path, Path(tmp))
        trivial_file = _build_trivial_fmu(Path(tmp))
        start = bench_start(fmu_file, check_uncached=False) if include_start else {}
        md = read_model_description(str(fmu_file))
        unzipdir = extract(str(fmu_file), unzipdir=str(Path(tmp) / "unzipped"))
        vr = {v.name: v.valueReference for v in md.modelVariables}
        out_vrs = [v.valueReference for v in md.modelVariables if v.causality == "output" and v.type == "Real"]
        in_vrs = [vr["knee.flexion"], vr["quadriceps.force"]]
        sweep = list(_sweep(n_steps))

        fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir, modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="bench")
        fmu.instantiate(loggingOn=False)
        try:
            if model_file is not None:
                model_file = Path(model_file).resolve()
                fmu.setString([vr["model_file"]], [str(model_file)])
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.setReal(in_vrs, [sweep[0][0], 100.0])
            fmu.exitInitializationMode()

            # the knee FMU's step with the calls of one communication step, the trivial FMU's stepped alongside
            # (the ratio under the same load); nothing else in the loop: a third copy of the model's arrays
            # stepped in it evicts the FMU's from the caches
            step_times = []
            trivial = _Trivial(trivial_file, Path(tmp))
            t = 0.0
            for k, (flexion, quad) in enumerate(sweep):
                trivial.step(k)
                t0 = time.perf_counter()
                fmu.setReal(in_vrs, [flexion, quad])
                fmu.doStep(currentCommunicationPoint=t, communicationStepSize=STEP)
                fmu.getReal(out_vrs)
                step_times.append(time.perf_counter() - t0)
                t = (k + 1) * STEP
            # the same with raw ctypes calls on preallocated buffers, as knee_fmu.cosim's master makes them
            # (no per-call list and ctypes-array building of fmpy's convenience methods)
            raw_times, raw_trivial = [], []
            knee_raw, trivial_raw = _RawStep(fmu, in_vrs, out_vrs), _RawStep(trivial.fmu, trivial.ins, trivial.outs)
            for k, (flexion, quad) in enumerate(sweep):
                t0 = time.perf_counter()
                trivial_raw.step((float(k), 1.0), (n_steps + k) * STEP)
                t1 = time.perf_counter()
                knee_raw.step((flexion, quad), (n_steps + k) * STEP)
                t2 = time.perf_counter()
                raw_trivial.append(t1 - t0)
                raw_times.append(t2 - t1)
            trivial.close()
            trivial_step = statistics.median(trivial.times)

            # the Python API and the in-process layers in a fresh process: where a process already stepped one copy
            # of the package (the FMU bundles its own), numba's argument typing confuses the two packed-model
            # types and every call of a kernel with the packed model from Python costs ~100 us more
            inproc = _in_process(n_steps, model_file)
            layers, solve_median = inproc["layers"], inproc["api_step"]

            # the set/get calls alone (same values: no state change)
            setget = []
            for _ in sweep[-min(100, n_steps):]:
                t0 = time.perf_counter()
                fmu.setReal(in_vrs, [sweep[-1][0], sweep[-1][1]])
                fmu.getReal(out_vrs)
                setget.append(time.perf_counter() - t0)

            # state round trips
            get_times, set_times = [], []
            for _ in range(n_state):
                t0 = time.perf_counter()
                snapshot = fmu.getFMUstate()
                t1 = time.perf_counter()
                fmu.setFMUstate(snapshot)
                t2 = time.perf_counter()
                fmu.freeFMUstate(snapshot)
                get_times.append(t1 - t0)
                set_times.append(t2 - t1)
            pair = [g + s for g, s in zip(get_times, set_times)]
        finally:
            fmu.terminate()
            fmu.freeInstance()

    do_step = statistics.median(step_times)
    solve = solve_median
    nan = float("nan")
    slave, kernel = layers["slave"], layers.get("kernel", nan)
    compiled_solve, outputs = layers.get("solve", nan), layers.get("outputs", nan)
    return {
        "fmu_do_step": do_step,
        "trivial_do_step": trivial_step,
        "ratio_knee_to_trivial_do_step": do_step / trivial_step,
        "fmu_do_step_raw": statistics.median(raw_times),
        "trivial_do_step_raw": statistics.median(raw_trivial),
        "ratio_knee_to_trivial_do_step_raw": statistics.median(raw_times) / statistics.median(raw_trivial),
        "fmu_get_set_state": statistics.median(pair),
        "fmu_get_state": statistics.median(get_times),
        "fmu_set_state": statistics.median(set_times),
        "fmu_do_step_solve": solve,
        "fmu_do_step_overhead": do_step - solve,
        "fmu_set_get_real": statistics.median(setget),
        "ratio_set_get_real_to_trivial_do_step": statistics.median(setget) / trivial_step,
        "n_steps": n_steps,
        # per-layer split of one knee step (s, medians; they add up to fmu_do_step by construction)
        "layer_wrapper_ctypes": do_step - slave,
        "layer_python_slave": slave - kernel,
        "layer_knee_state": kernel - layers.get("solve_outputs_call", nan) + layers.get("call", nan),
        "layer_compiled_solve": compiled_solve,
        "layer_output_writing": outputs,
        "layer_in_process_slave_step": slave,
        "layer_compiled_step": kernel,
        "layer_compiled_step_call": layers.get("call", nan),
        "layer_compiled_step_fraction": inproc["compiled_step_fraction"],
        "ratio_compiled_solve_to_trivial_do_step": compiled_solve / trivial_step,
        **start,
    }


def main(argv=None) -> int:
    import argparse
    import json

    parser = argparse.ArgumentParser(description="Benchmark KneeModel.fmu doStep and FMU state calls (fmpy).")
    parser.add_argument("--fmu", default=None, help="KneeModel.fmu (default: build one into a temp folder)")
    parser.add_argument("--steps", type=int, default=300, help="1 ms communication steps (default 300)")
    parser.add_argument("--model", default=None, help="knee model TOML for the FMU's model_file parameter (default: its default model)")
    parser.add_argument("--start-only", action="store_true",
                        help="only the start-up figures (cold/warm fresh processes, outputs compared with the cache off)")
    args = parser.parse_args(argv)
    result = bench_start(args.fmu) if args.start_only else bench_fmu(args.fmu, n_steps=args.steps, model_file=args.model)
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
