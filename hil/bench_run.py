"""``hil bench run``: one scenario's speed, split by stage, beside a fixed reference workload.

Each repeat is a real run (controller process, lockstep, full recording). For the stage split the
functions of each stage are wrapped with a timer for one extra run; a stage's time is exclusive (a
recording write inside the controller wait counts as ``record``), and ``other`` is the loop's wall time
no stage claims (the runner's own bookkeeping). The instrumented run is slower by the timers' cost, so
its real-time factor is not the one reported.

The machine reference times a fixed pure-Python loop and a fixed MuJoCo workload (the harness's own
model, physics steps with no controller) in the same process, so figures from two machines (or one
machine under two loads) can be compared: divide by the reference.

Each run also reports the CPU seconds of the harness, the controller and the recorder's writer during the
loop (``loop_cpu_s``; Linux), which a loaded machine distorts far less than wall time.
"""

from __future__ import annotations

import math
import os
import statistics
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.startup import process_age_s

__all__ = ["STAGES", "StageTimer", "bench_run", "machine_reference", "process_age_s"]

#: Stage -> (module, class or None for a module function, attribute) of the functions timed for it.
#: A target that does not exist (the code moved) is listed under ``unmeasured`` instead of failing.
STAGES: dict[str, list[tuple[str, str | None, str]]] = {
    "physics": [("hil.plant", "Plant", n) for n in ("step", "advance", "truth", "set_command")],
    "sensors": [("hil.sensors", "SensorSuite", "due"), ("hil.sensors", "SensorSuite", "sample")],
    "faults": [("faults.engine", "FaultEngine", n) for n in ("step", "frame", "link_bytes", "wait", "rx")],
    "encode": [("hil.links.mavlink", "MavlinkCodec", "pack")]
    + [("hil.links.protocol", None, n) for n in ("attitude", "imu", "mocap", "tactile", "tick", "heartbeat", "position_target")],
    "transport": [("hil.links.udp", "MavlinkEndpoint", "send_bytes"), ("hil.links.udp", "MavlinkEndpoint", "flush"), ("hil.can_bridge", "CanBridge", "publish")],
    "controller_wait": [("hil.clock", "Clock", "wait_answer"), ("hil.links.udp", "MavlinkEndpoint", "poll"), ("hil.links.mavlink", "MavlinkCodec", "parse"), ("hil.runner", "Runner", "_handle")],
    "record": [
        ("hil.record.writer", "Recorder", "write_json"),
        ("hil.record.writer", "Recorder", "write_proto"),
        ("hil.runner", "Runner", "_record_truth"),
        ("hil.runner", "Runner", "record_raw"),
        ("hil.runner", "Runner", "_record_timing"),
    ],
}  # fmt: skip


@dataclass
class StageTimer:
    """Exclusive wall time (s) and call counts per stage, from wrapped functions."""

    seconds: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    calls: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    unmeasured: list[str] = field(default_factory=list)
    active: bool = False  # True while the runner's loop runs
    _stack: list[float] = field(default_factory=list)

    def _loop_gate(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        def gated(*args: Any, **kwargs: Any) -> Any:
            self.active = True
            try:
                return fn(*args, **kwargs)
            finally:
                self.active = False

        return gated

    def wrap(self, stage: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        """``fn`` timed into ``stage``; time spent in other wrapped functions it calls is theirs."""
        clock = time.perf_counter
        stack = self._stack
        seconds, calls = self.seconds, self.calls

        def timed(*args: Any, **kwargs: Any) -> Any:
            if not self.active:  # start-up (waiting for the HEARTBEAT) and the end are not the loop's
                return fn(*args, **kwargs)
            t0 = clock()
            stack.append(0.0)
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                seconds[stage] += dt - stack.pop()
                calls[stage] += 1
                if stack:
                    stack[-1] += dt

        return timed

    @contextmanager
    def installed(self) -> Iterator[None]:
        """Every :data:`STAGES` target wrapped for the duration (class or module attribute), then restored."""
        import importlib

        from hil.runner import Runner

        undo: list[tuple[Any, str, Any]] = [(Runner, "_loop", Runner.__dict__["_loop"])]
        Runner._loop = self._loop_gate(Runner._loop)  # type: ignore[method-assign]
        try:
            for stage, targets in STAGES.items():
                for mod_name, cls_name, attr in targets:
                    try:
                        owner: Any = importlib.import_module(mod_name)
                        if cls_name is not None:
                            owner = getattr(owner, cls_name)
                        orig = owner.__dict__[attr] if cls_name is not None else getattr(owner, attr)
                    except (ImportError, AttributeError, KeyError):
                        name = f"{mod_name}.{cls_name + '.' if cls_name else ''}{attr}"
                        self.unmeasured.append(name)
                        continue
                    undo.append((owner, attr, orig))
                    setattr(owner, attr, self.wrap(stage, orig))
            yield
        finally:
            for owner, attr, orig in reversed(undo):
                setattr(owner, attr, orig)


def machine_reference(repeats: int = 3) -> dict[str, float]:
    """Best-of-``repeats`` seconds of a fixed pure-Python loop and of 5,000 MuJoCo steps of the harness's
    model (a hovering vehicle with no controller), and the load average when they ran."""

    def python_work() -> int:
        acc = 0
        for i in range(1_000_000):
            acc = (acc + i * i) % 1_000_003
        return acc

    import mujoco

    from hil.plant import Wall, World, model_xml

    model = mujoco.MjModel.from_xml_string(model_xml(World(wall=Wall(x_m=2.0))))
    data = mujoco.MjData(model)

    def mujoco_work() -> None:
        mujoco.mj_resetData(model, data)
        for _ in range(5000):
            mujoco.mj_step(model, data)

    def best(fn: Callable[[], object]) -> float:
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return min(times)

    return {
        "python_loop_s": best(python_work),
        "mujoco_5000_steps_s": best(mujoco_work),
        "loadavg_1min": os.getloadavg()[0],
        "cpus": float(os.cpu_count() or 0),
    }


def _proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (Linux /proc; NaN elsewhere or once it is gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


@contextmanager
def _loop_cpu(into: dict[str, float]) -> Iterator[None]:
    """Fill ``into`` with the CPU seconds each process spent during the runner's loop: the harness (this
    process, its recorder thread included), the controller and the recorder's writer process. On a
    loaded machine these say more than wall time: the loop's wall is roughly the larger of the harness's
    and the controller's CPU time plus the waits between them."""
    from hil.runner import Runner

    orig = Runner.__dict__["_loop"]

    def measured(self: Any, *args: Any, **kwargs: Any) -> Any:
        pids = {
            "controller": self.proc.pid if self.proc is not None else -1,
            "recorder": self.rec._proc.pid if self.rec is not None else -1,  # noqa: SLF001
        }
        t0 = {k: _proc_cpu_s(p) for k, p in pids.items()}
        h0 = time.process_time()
        try:
            return orig(self, *args, **kwargs)
        finally:
            into["harness"] = time.process_time() - h0
            for k, p in pids.items():
                into[k] = _proc_cpu_s(p) - t0[k]

    Runner._loop = measured  # type: ignore[method-assign]
    try:
        yield
    finally:
        Runner._loop = orig  # type: ignore[method-assign]


def _one(scenario_path: Path, out: Path, seed: int | None, controller: str | None) -> dict[str, Any]:
    from hil.runner import run
    from hil.scenario import load_scenario

    sc = load_scenario(scenario_path)
    cpu: dict[str, float] = {}
    with _loop_cpu(cpu):
        res = run(sc, out, seed=seed, controller=controller, scenario_path=scenario_path)
    return {
        "passed": res.verdict.passed,
        "reason": res.verdict.reason,
        "sim_time_s": res.sim_time_s,
        "wall_time_s": res.wall_time_s,
        "loop_wall_s": res.loop_wall_s,
        "realtime_factor": res.realtime_factor,
        "command_realtime_factor": res.sim_time_s / res.wall_time_s if res.wall_time_s > 0 else 0.0,
        "startup_heartbeat_s": res.startup_heartbeat_s,
        "startup_first_tick_s": res.startup_first_tick_s,
        "ticks": int(round(res.sim_time_s * sc.rates.control_hz)),
        "steps": int(round(res.sim_time_s * sc.rates.physics_hz)),
        "loop_cpu_s": cpu,
    }


def bench_run(
    scenario_path: Path,
    out: Path,
    *,
    repeats: int = 5,
    seed: int | None = None,
    controller: str | None = None,
) -> dict[str, Any]:
    """Median loop and whole-run real-time factors over ``repeats`` runs, the per-tick stage split of
    one instrumented run, and the machine reference."""
    first_age = process_age_s()  # imports up to here: the start-up a `hil run` pays before its run
    runs = [_one(scenario_path, out, seed, controller) for _ in range(repeats)]
    timer = StageTimer()
    with timer.installed():
        inst = _one(scenario_path, out, seed, controller)
    loop = inst["loop_wall_s"]
    ticks = max(inst["ticks"], 1)
    stages = {s: timer.seconds.get(s, 0.0) for s in STAGES}
    stages["other"] = max(loop - sum(stages.values()), 0.0)
    return {
        "scenario": str(scenario_path),
        "controller": controller,
        "repeats": repeats,
        "passed": all(r["passed"] for r in runs),
        "sim_time_s": runs[0]["sim_time_s"],
        "loop_realtime_factor_median": statistics.median(r["realtime_factor"] for r in runs),
        "command_realtime_factor_median": statistics.median(r["command_realtime_factor"] for r in runs),
        # CPU seconds per simulated second spent in the loop, per process (median over the runs)
        "loop_cpu_per_sim_s_median": {
            k: statistics.median(r["loop_cpu_s"][k] / r["sim_time_s"] for r in runs)
            for k in ("harness", "controller", "recorder")
            if all(k in r["loop_cpu_s"] and r["sim_time_s"] > 0 for r in runs)
        },
        "harness_import_s": first_age,
        # the first run's: from this process's start (the `hil` command) to the controller's first
        # HEARTBEAT and to the first tick (later repeats reuse the imports)
        "startup_heartbeat_s": runs[0]["startup_heartbeat_s"],
        "startup_first_tick_s": runs[0]["startup_first_tick_s"],
        "runs": runs,
        "stage_split": {
            "ticks": inst["ticks"],
            "loop_wall_s": loop,
            "ms_per_tick": {s: 1e3 * v / ticks for s, v in stages.items()},
            "share": {s: (v / loop if loop > 0 else 0.0) for s, v in stages.items()},
            "calls": dict(timer.calls),
            "unmeasured": timer.unmeasured,
        },
        "machine_reference": machine_reference(),
        "stage_functions": {s: [".".join(x for x in t if x) for t in ts] for s, ts in STAGES.items()},
        "versions": _versions(),
    }


def _versions() -> dict[str, str]:
    import platform

    import mujoco

    return {"python": platform.python_version(), "mujoco": mujoco.__version__}


def summary_rows(result: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(stage, ms per tick, share) rows of a :func:`bench_run` result, for a table."""
    split = result["stage_split"]
    return [
        (s, f"{split['ms_per_tick'][s]:.3f}", f"{100 * split['share'][s]:.0f} %")
        for s in split["ms_per_tick"]
    ]
