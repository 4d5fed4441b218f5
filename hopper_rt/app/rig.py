"""The rig commands: the runtime on a driver, bring-up, and the log tools.

``hopper run``, ``bench``, ``replay``, ``faults``, ``plc-sim``, ``stage``, ``calib zero|signs``
and ``log``.

Every loop here is the one tick pipeline (:func:`hopper_rt.runtime.pipeline.build_runtime`).
The hardware drivers add their own options (``add_args``) and build themselves from them
(``from_args``); the rehearsal peers (the emulated PLC, the simulated servos) travel with the
driver in a :class:`~hopper_rt.runtime.pipeline.Rig` and stop with it. Building the parser
imports no numpy (the driver modules it asks for their options are light).
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
from pathlib import Path
from typing import Any

from hopper_rt.app.common import add_actuator_limits_arg, add_json_arg
from hopper_rt.core.errors import CalibrationError, UsageError
from hopper_rt.core.names import ADS_TCP_PORT, PLC_CLOCKS, PLC_WATCHDOG_CYCLES, STAGES

__all__ = ["add_commands", "make_rig"]

DRIVER_CHOICES = ("sim", "ads", "can", "replay", "mujoco")
"""What ``hopper run --driver`` offers (``replay`` also reads recorded CAN traffic)."""


def make_rig(args: argparse.Namespace, rf: Any, limits: Any) -> Any:
    """Build the driver of ``--driver`` (not yet open) with what it needs around it.

    For a rehearsal that is the emulated PLC (``--sim-plc``, on an ephemeral port) or the
    simulated servos (``--sim-servos``), and the simulated plant's true rail state for the log.

    Returns:
        A :class:`~hopper_rt.runtime.pipeline.Rig`.

    """
    import numpy as np

    from hopper_rt.drivers import driver_class
    from hopper_rt.runtime.pipeline import Rig

    name = args.driver
    if name == "mujoco":
        from hopper_rt.drivers.mujoco import kwargs_from_args

        return Rig(driver_class("mujoco")(**kwargs_from_args(
            args, rf.robot, rf.controller.touchdown.start_angle_rad)))
    if name == "ads" and getattr(args, "sim_plc", False):
        # rehearsal: the emulated PLC served from threads of this process, on the loop's CPU
        from hopper_rt.drivers.plc_emulator import EmulatedPlc

        plc = EmulatedPlc(rf, clock=args.plc_clock, port=0).start()
        try:
            drv = driver_class("ads").from_args(
                argparse.Namespace(**{**vars(args), "ads_ip": plc.ip, "ads_tcp_port": plc.port}),
                rf, limits)
        except BaseException:
            plc.stop()
            raise
        sim = plc.plc.sim
        return Rig(drv, truth=lambda: (float(sim.q[0]), float(sim.v[0])), peers=[plc])
    if name == "can" and getattr(args, "sim_servos", False):
        # rehearsal: simulated moteus servos on the same (virtual) bus, the plant hanging
        from hopper_rt.core.sim import SimOptions, Simulator
        from hopper_rt.drivers.can_sim import SimServos

        sim = Simulator(rf.robot, SimOptions(actuator_limits="torque", clamped=True))
        sim.reset(np.array([0.5, rf.controller.flight.angle_rad,
                            -2 * rf.controller.flight.angle_rad]))
        servos = SimServos({"interface": args.can_interface, "channel": args.can_channel},
                           sim, servo_ids=tuple(args.servo_ids),
                           can_protocol=args.can_protocol).start()
        try:
            drv = driver_class("can").from_args(args, rf, limits)
        except BaseException:
            servos.stop()
            raise
        return Rig(drv, truth=lambda: (float(sim.q[0]), float(sim.v[0])), peers=[servos])
    if name == "replay" and not args.log:
        raise UsageError("hopper run --driver replay needs --log LOG")
    return Rig(driver_class(name).from_args(args, rf, limits))


def _interrupt(signum: int, _frame: object) -> None:
    """SIGTERM/SIGHUP outside the loop: abort the setup like Ctrl-C (cleanly)."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def _stop_signals_interrupt() -> Any:
    """Make SIGTERM and SIGHUP act like Ctrl-C while a command sets up or winds down.

    The loop itself handles all three: it stops like its end.
    """
    previous = {}
    for name in ("SIGTERM", "SIGHUP"):
        sig = getattr(signal, name, None)
        if sig is not None:
            previous[sig] = signal.signal(sig, _interrupt)
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def preflight(args: argparse.Namespace, rf: Any) -> dict[str, Any] | None:
    """Measure the machine's floor for a second before ``hopper run`` on ads/can in real time.

    Says plainly (stderr) whether this machine can hold 1 kHz now.
    """
    if not args.realtime or args.driver not in ("ads", "can"):
        return None
    from hopper_rt.runtime.bench import machine_floor

    floor = machine_floor(rf, 1.0)
    print(f"hopper run: preflight: {floor['text']}", file=sys.stderr, flush=True)
    return floor


def cmd_run(args: argparse.Namespace) -> int:
    """Run ``hopper run``: the fixed-rate runtime on a driver.

    Exit code 1 when the supervisor latched.
    """
    from hopper_rt.app.common import emit, load_robot_args, out_folder, run_meta
    from hopper_rt.app.progress import Progress
    from hopper_rt.core.compiled import describe as describe_core
    from hopper_rt.core.compiled import status as core_status
    from hopper_rt.runtime.bench import machine_floor
    from hopper_rt.runtime.loop import MonotonicClock, realtime_setup, rt_throttled
    from hopper_rt.runtime.pipeline import build_runtime, open_log, summarize_log

    rf = load_robot_args(args)
    limits = rf.safety.stage(args.stage)
    with _stop_signals_interrupt():
        warmup = None  # the pipeline's default: a warm-up in real time
        # pin first: threads the driver starts (ADS router, simulated servos) share the CPU
        rt = realtime_setup(rt_priority=50 if args.rt else None) if args.realtime else {}
        wait = args.wait
        if rt.get("sched_fifo") and wait == "spin" and rt_throttled():
            # measured here: 254 missed deadlines in 5 s, the throttle's 50 ms of every second
            wait = "sleep"
            print("hopper run: SCHED_FIFO with the kernel's real-time throttle on "
                  "(sched_rt_runtime_us): busy-waiting would be stopped 50 ms every second, so "
                  "the loop sleeps between ticks (set sched_rt_runtime_us to -1 to busy-wait)",
                  file=sys.stderr)
        if args.realtime:
            rt["busy_wait"] = wait == "spin"
        with contextlib.ExitStack() as stack:
            rig = make_rig(args, rf, limits)
            stack.callback(rig.close)  # zero torque and disable, then the peers stop
            driver = rig.driver
            driver.calibration = rf.robot.calibration
            driver.open()  # a driver that cannot open ends the command here, nothing left
            floor = preflight(args, rf)
            folder = out_folder(args, "run")
            runtime = build_runtime(rf, driver, limits=limits, period_s=args.period,
                                    estimator=args.estimator, clock=MonotonicClock(wait),
                                    realtime=args.realtime, truth=rig.truth,
                                    warmup_ticks=warmup, handle_signals=True)
            meta = run_meta(rf, args.driver, {"stage": args.stage, "command": sys.argv,
                                              "period_s": args.period,
                                              "warmup_ticks": runtime.warmup_ticks,
                                              "core": core_status()["path"],
                                              "tick": runtime.tick})
            writer = open_log(folder, meta, csv=not args.no_csv)
            stack.callback(writer.close)
            runtime.writer = writer
            if args.target is not None:
                runtime.controller.state.target_m = args.target
            runtime.start()
            duration = args.duration
            available = driver.ticks_available()
            if available is not None:
                # a log ends: run its length at most (the driver would repeat its last row)
                duration = min(duration, available * args.period)
            with Progress("run") as prog:
                stats = runtime.run(duration_s=duration, progress=prog, rt=rt)
            writer.close()
            stats.log_error = stats.log_error or writer.failed
        sup = runtime.supervisor
        first = sup.first_fault
        simulated = args.driver in ("sim", "mujoco") or bool(
            getattr(args, "sim_plc", False) or getattr(args, "sim_servos", False))
        if (first is not None and first.code.name == "OVERRUN" and args.realtime
                and floor is None):
            floor = machine_floor(rf, 1.0)  # was it this machine? (the run is over)
        summary = summarize_log(folder, stats, sup, floor=floor, simulated=simulated)
    summary["driver"] = args.driver
    summary["core"] = core_status()
    if floor is not None:
        summary["preflight"] = floor
    t = summary
    stop = ""
    if stats.interrupted:
        stop = (f", stopped by {stats.stop_signal or 'request'} (zero torque "
                f"{'written' if stats.zero_torque_written else 'NOT written'}, disable sent)")
    lines = [f"hopper run: {rf.robot.name} on '{args.driver}', {t['ticks']} ticks "
             f"({'real time' if args.realtime else 'as fast as possible'})" + stop,
             "  apex heights [m] " + " ".join(f"{h:.3f}" for h in t["apex_heights"])
             + f"  ({t['apex_source']}"
             + (f", before the trip at t = {t['apexes_until_t']} s" if first is not None
                else "") + ")",
             f"  NRMSE            {t['nrmse']}",
             f"  tick compute     p50 {t.get('tick_compute_p50_us')} us, p99 "
             f"{t.get('tick_compute_p99_us')} us, max {t.get('tick_compute_max_us')} us",
             f"  start lateness   p99 {t.get('lateness_p99_us')} us",
             f"  missed deadlines {t.get('missed_deadlines')} ({t.get('missed_per_10k')} per 10k"
             f"; warm-up {stats.warmup_ticks} ticks not counted)",
             "  real-time        " + (", ".join(f"{k} {'on' if v else 'off'}"
                                                for k, v in stats.realtime.items())
                                      or "none (as fast as possible: no wall-clock deadlines)"),
             f"  core             {describe_core(t['core'])}",
             f"  tick             {stats.tick}",
             f"  safety           latched {sup.latched}, faults "
             + (", ".join(f"{k} x{n}" for k, n in t["safety"]["fault_counts"].items())
                or "none") + f", clamps {sup.clamp_counts}",
             f"  log              {t['log']}",
             f"  plot             {t['plot']}"]
    if t.get("log_error"):
        lines.append(f"  LOG INCOMPLETE   {t['log_error']}")
    if first is not None:
        lines.append(f"  {t['verdict']}")
    emit(args, summary, "\n".join(lines))
    return 1 if sup.latched else 0


def cmd_bench(args: argparse.Namespace) -> int:
    """Run ``hopper bench``: tick timing on the simulated rig, log cost, replay and simulator speed.

    ``--check``: the machine's floor alone (exit code 1 when it cannot hold 1 kHz).
    """
    import time

    import numpy as np

    from hopper_rt.app.common import emit, load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.core.compiled import describe as describe_core
    from hopper_rt.core.compiled import status as core_status
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.logs.store import LogWriter
    from hopper_rt.runtime.bench import (
        BENCH_ROUNDS,
        BENCH_TARGETS,
        bench_floor,
        bench_loop,
        machine_floor,
        merged_stats,
        over_floor,
    )
    from hopper_rt.runtime.loop import LOG_COLUMNS, RunStats, realtime_setup
    from hopper_rt.studies.scenario import run_jumping

    rf = load_robot_args(args)
    if args.check:  # the preflight alone: can this machine hold 1 kHz now?
        floor = machine_floor(rf, 1.0)
        emit(args, floor, f"hopper bench --check: {floor['text']}")
        return 0 if floor["holds_1khz"] else 1
    results: dict[str, Any] = {}
    tmp = Path(args.out or "runs/bench")
    tmp.mkdir(parents=True, exist_ok=True)
    # 1. the real-time loop on the simulated rig, busy-waiting (the default) and sleeping, and
    # the machine's floor for any loop (same clock and CPU, trivial fixed work); interleaved
    rt = realtime_setup()
    chunk = max(args.ticks // BENCH_ROUNDS, 1)
    runs: dict[str, list[RunStats]] = {"spin": [], "sleep": [], "floor": []}
    with Progress("bench: loop (spin, sleep, floor)") as prog:
        for r in range(BENCH_ROUNDS):
            for i, kind in enumerate(runs):
                if kind == "floor":
                    runs[kind].append(bench_floor(rf, chunk))
                else:
                    runs[kind].append(bench_loop(rf, chunk, kind, tmp / f"loop-{kind}"))
                prog((r * len(runs) + i + 1) / (BENCH_ROUNDS * len(runs)))
    stats = merged_stats(runs["spin"])
    results.update(stats.timing())
    results["ticks"] = stats.ticks
    results["realtime"] = {**rt, "busy_wait": True}
    results["sleep_wait"] = merged_stats(runs["sleep"]).timing()
    floor = merged_stats(runs["floor"]).timing()
    results["floor_work_p50_us"] = floor["tick_compute_p50_us"]
    results["floor_work_p99_us"] = floor["tick_compute_p99_us"]
    results["floor_missed_per_10k"] = floor["missed_per_10k"]
    judged = over_floor(runs["spin"], runs["floor"])
    results["missed_over_floor_per_10k"] = judged["missed_over_floor_per_10k"]
    results["missed_by_round"] = judged["by_round"]
    results["bench_rounds"] = BENCH_ROUNDS
    results["core"] = core_status()
    # 2. log writer cost per row in the loop's process (background writer vs inline blocks)
    for mode, bg in (("log_writer_us_per_tick", True), ("log_writer_inline_us_per_tick", False)):
        w = LogWriter(tmp / f"logcost-{bg}", LOG_COLUMNS, {}, background=bg)
        n = 20000
        per = np.zeros(n)
        for i in range(n):
            t0_ns = time.perf_counter_ns()
            row = w.row()
            row[:] = 1.2345
            w.commit()
            per[i] = time.perf_counter_ns() - t0_ns
        w.close(csv=False)
        results[mode] = round(float(np.median(per)) * 1e-3, 3)
        results[mode.replace("_us_per_tick", "_max_us")] = round(float(per.max()) * 1e-3, 1)
    # 3. simulator real-time factor: 10 s of jumping as fast as possible
    t0 = time.perf_counter()
    res = run_jumping(rf.robot, rf.controller, duration_s=10.0, limits=rf.safety.stage("ground"),
                      options=SimOptions(actuator_limits="torque"))
    wall = time.perf_counter() - t0
    results["sim_realtime_factor"] = round(float(res.t[-1]) / wall, 2)
    # 4. replay speed of a 20 s run's log (recorded as fast as possible)
    from hopper_rt.runtime.replay import replay_log

    bench_loop(rf, 20_000, "spin", tmp / "replay-input", realtime=False)
    t0 = time.perf_counter()
    rep = replay_log(tmp / "replay-input", rf, out=tmp / "replay", plot=False)
    wall = time.perf_counter() - t0
    results["replay_speedup"] = round(rep["ticks"] * 1e-3 / wall, 2)
    # 5. the log writer's CSV formatting, on the replay's input rows (its measured channels)
    from hopper_rt.logs.store import read_log
    from hopper_rt.runtime.bench import csv_format_cost

    logged = read_log(tmp / "replay-input").columns
    results.update(csv_format_cost(np.column_stack(list(logged.values()))[:4000]))
    results["tick"] = stats.tick
    results["replay_max_command_difference"] = rep["max_command_difference"]
    results["machine_idle"] = results["floor_missed_per_10k"] <= BENCH_TARGETS["missed_per_10k"][1]
    results["targets"] = {
        key: {"value": results[key], "target": f"{op} {limit:g}",
              "met": results[key] <= limit if op == "<=" else results[key] >= limit}
        for key, (op, limit) in BENCH_TARGETS.items()}
    verdict = "; ".join(f"{key} {t['target']}: {'met' if t['met'] else 'NOT met'}"
                        for key, t in results["targets"].items())
    if not results["machine_idle"]:
        verdict += (f" (the machine floor alone missed {results['floor_missed_per_10k']} per 10k:"
                    " the machine was not idle, so the deadline figure is not conclusive)")
    sw = results["sleep_wait"]
    lines = [f"hopper bench ({BENCH_ROUNDS} interleaved rounds of each loop; machine noise "
             "applies)",
             f"  tick compute      p50 {results['tick_compute_p50_us']} us, p99 "
             f"{results['tick_compute_p99_us']} us, p99.9 {results['tick_compute_p999_us']} us, "
             f"max {results['tick_compute_max_us']} us",
             f"  start lateness    p99 {results['lateness_p99_us']} us",
             f"  missed deadlines  {results['missed_deadlines']} in {results['ticks']} ticks "
             f"({results['missed_per_10k']} per 10k; the floor's loop of the same rounds "
             f"{results['floor_missed_per_10k']}: the runtime adds "
             f"{results['missed_over_floor_per_10k']} per 10k)",
             f"  --wait sleep      compute p99 {sw['tick_compute_p99_us']} us, p99.9 "
             f"{sw['tick_compute_p999_us']} us, missed {sw['missed_per_10k']} per 10k",
             f"  machine floor     a loop doing 20 ABA calls a tick ({results['floor_work_p50_us']}"
             f" us): work p99 {results['floor_work_p99_us']} us, missed "
             f"{results['floor_missed_per_10k']} per 10k",
             f"  log writer        {results['log_writer_us_per_tick']} us per tick, max "
             f"{results['log_writer_max_us']} us (background process; inline blocks: "
             f"{results['log_writer_inline_us_per_tick']} us, max "
             f"{results['log_writer_inline_max_us']} us)",
             f"  simulator         {results['sim_realtime_factor']} x real time",
             f"  replay            {results['replay_speedup']} x real time",
             f"  log CSV           {results['log_csv_us_per_row']} us per row compiled "
             f"(Python {results['log_csv_python_us_per_row']} us, the same text; "
             f"{results['log_csv_columns']} columns)",
             f"  core              {describe_core(results['core'])}",
             f"  tick              {results['tick']}",
             "  real-time         " + ", ".join(f"{k} {'on' if v else 'off'}"
                                               for k, v in results["realtime"].items()),
             "  targets           " + verdict]
    emit(args, results, "\n".join(lines))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """Run ``hopper replay LOG``."""
    from hopper_rt.app.common import emit, load_robot_args, out_folder
    from hopper_rt.app.progress import Progress
    from hopper_rt.runtime.replay import COMMAND_TOLERANCE_NM

    rf = load_robot_args(args)
    folder = out_folder(args, "replay")
    with Progress("replay") as prog:
        res = replay_log_fn()(args.log, rf, out=folder, realtime=args.realtime, stage=args.stage,
                              progress=prog, resample=args.resample)
    first = res.get("first_difference_tick")
    lines = [f"hopper replay: {res['ticks']} ticks of {args.log}",
             f"  max command difference {res['max_command_difference']} N m",
             "  differing ticks        " + (
                 f"{res['differing_ticks']} (more than {COMMAND_TOLERANCE_NM:g} N m), the first "
                 f"at tick {first}, t = {res['first_difference_t']:.3f} s"
                 + (f", in {res['first_difference_phase']}"
                    if "first_difference_phase" in res else "")
                 if first is not None else "none: the commands are reproduced"),
             f"  safety trips           {len(res['trips'])}"]
    for tr in res["trips"][:10]:
        lines.append(f"    tick {tr['tick']} t={tr['t']:.4f} s {tr['code']} joint {tr['joint']} "
                     f"value {tr['value']:.4g} limit {tr['limit']:.4g}")
    lines.append(f"  output log             {res['output_log']}")
    if "plot" in res:
        lines.append(f"  plot                   {res['plot']}")
    emit(args, res, "\n".join(lines))
    return 0


def replay_log_fn() -> Any:
    """Return the replay implementation (imported lazily)."""
    from hopper_rt.runtime.replay import replay_log

    return replay_log


def cmd_log_import_scope(args: argparse.Namespace) -> int:
    """Run ``hopper log import-scope SCOPE.csv -o log.csv``."""
    from hopper_rt.app.common import emit
    from hopper_rt.logs.scope import DEFAULT_MAP, import_scope, parse_pairs
    from hopper_rt.logs.store import read_log

    mapping = {**DEFAULT_MAP, **parse_pairs(args.map, "map")}
    scales: dict[str, float] = {}
    for k, v in parse_pairs(args.scale, "scale").items():
        try:
            scales[k] = float(v)
        except ValueError:
            raise UsageError(f"--scale {k}={v!r}: the factor is not a number") from None
    out = import_scope(args.scope, args.output, mapping, scales,
                       hanging_height_m=args.hanging)
    log = read_log(out)
    res = {"output": str(out), "source": args.scope, "rows": len(log),
           "duration_s": float(log.t[-1] - log.t[0]), "columns": list(log.columns),
           "channels": {k: v for k, v in mapping.items() if k in log.columns},
           "scales": scales, "hanging_height_m": args.hanging}
    emit(args, res, f"hopper log import-scope: wrote {out}: {res['rows']} rows, "
                    f"{res['duration_s']:.3f} s, columns {', '.join(res['columns'])}")
    return 0


def cmd_log_export(args: argparse.Namespace) -> int:
    """Run ``hopper log export LOG --to csv|parquet|mcap``."""
    from hopper_rt.app.common import emit
    from hopper_rt.app.progress import Progress
    from hopper_rt.logs.export import export_columns, export_log
    from hopper_rt.logs.store import read_log

    log = read_log(args.log)
    with Progress(f"export {args.to}") as prog:
        path = export_log(log, args.to, args.output, progress=prog)
    cols = list(export_columns(log))
    res = {"output": str(path), "source": args.log, "format": args.to, "rows": len(log),
           "columns": cols}
    emit(args, res, f"hopper log export: wrote {path} ({args.to}, {len(log)} rows, "
                    f"{len(cols)} channels)")
    return 0


def cmd_plc_sim(args: argparse.Namespace) -> int:
    """Serve the emulated PLC on 127.0.0.1 until --duration or Ctrl-C (``hopper plc-sim``)."""
    from hopper_rt.app.common import emit
    from hopper_rt.drivers.plc_emulator import serve

    res = serve(args.robot, args.duration, clock=args.clock, port=args.tcp_port,
                watchdog_cycles=args.watchdog_cycles,
                ready_to=sys.stderr if args.json else sys.stdout)
    emit(args, res, f"hopper plc-sim: served {res['served_s']:.1f} s, {res['cycles']} PLC "
                    f"cycles ({res['clock']} clock), watchdog "
                    f"{'tripped' if res['watchdog_tripped'] else 'armed'} at the end")
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    """Run ``hopper faults``: the fault-injection matrix, on every stage with its shipped limits."""
    from hopper_rt.app.common import emit, load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.bringup.fault_matrix import run_matrix

    rf = load_robot_args(args)
    stages = tuple(args.stage) if args.stage else STAGES
    with Progress("faults") as prog:
        rows = run_matrix(rf, progress=prog, stages=stages)
    ok = all(r["passed"] for r in rows)
    lines = [f"hopper faults: {sum(r['passed'] for r in rows)}/{len(rows)} cases pass "
             f"({rf.robot.name}, stages {', '.join(stages)}, each with its trip action)"]
    for r in rows:
        lines.append(f"  {'PASS' if r['passed'] else 'FAIL'}  {r['stage']:<12} "
                     f"{r['trip_action']:<4} {r['case']:<30} -> {r['tripped'] or 'no trip'}"
                     + (f" after {r['latency_ticks']} tick(s)" if r["latency_ticks"] is not None
                        else "")
                     + (f" ({r['reaction_problem']})" if r["reaction_problem"] else ""))
    lines.append("  criteria: " + "; ".join(sorted({f"{r['trip_action']}: "
                                                   + r["criterion"].split("; ", 1)[-1]
                                                   for r in rows if r["expected"]})))
    emit(args, {"passed": ok, "cases": rows}, "\n".join(lines))
    return 0 if ok else 1


def cmd_stage(args: argparse.Namespace) -> int:
    """Run ``hopper stage STAGE``."""
    from hopper_rt.app.common import emit, load_robot_args, out_folder
    from hopper_rt.bringup.stage import run_stage

    rf = load_robot_args(args)
    folder = out_folder(args, f"stage-{args.stage}")
    limits = rf.safety.stage(args.stage)
    with _stop_signals_interrupt():
        rig = None
        if args.driver != "sim":
            rig = make_rig(args, rf, limits)
            rig.driver.calibration = rf.robot.calibration
        try:
            res = run_stage(rf, args.stage, folder, pull=not args.no_pull,
                            driver=rig.driver if rig else None, handle_signals=rig is not None,
                            say=lambda text: print(f"\n>>> {text}\n", flush=True))
        finally:
            if rig is not None:
                rig.close()
    where = "simulated plant, scripted pull" if rig is None else f"driver {args.driver}"
    lines = [f"hopper stage {args.stage} ({where}): {'PASS' if res['passed'] else 'FAIL'}"]
    for ch in res["checks"]:
        lines.append(f"  {'PASS' if ch['passed'] else 'FAIL'}  {ch['check']}"
                     + (f" (tick {ch['tick']})" if ch.get("tick") is not None else "")
                     + (f": {ch['problem']}" if ch.get("problem") else ""))
    lines += [f"  log  {res['log']}", f"  plot {res['plot']}"]
    emit(args, res, "\n".join(lines))
    return 0 if res["passed"] else 1


def cmd_calib(args: argparse.Namespace) -> int:
    """Run ``hopper calib zero|signs``."""
    import numpy as np

    from hopper_rt.app.common import load_robot_args
    from hopper_rt.bringup.zeroing import REFERENCE_POSE
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers.sim import SimDriver

    if args.write and not args.model:
        raise UsageError("hopper calib --write needs --model FILE, the robot file to write "
                         "(make an editable copy first: hopper model copy ghent my_ghent.toml)")
    rf = load_robot_args(args)
    if args.driver != "sim":
        from hopper_rt.bringup.zeroing import CALIB_STAGE

        with _stop_signals_interrupt():
            rig = make_rig(args, rf, rf.safety.stage(CALIB_STAGE))
            rig.driver.calibration = rf.robot.calibration
            try:
                with rig.driver:
                    res = _calibrate(args, rig.driver, rf, realtime=True)
            finally:
                rig.close()
        return _calib_report(args, res)
    plant = rf.robot
    if args.sim_effect:
        from hopper_rt.calib.synth import parse_effect_spec, truth_robot

        hidden = dict(parse_effect_spec(e, option="--sim-effect") for e in args.sim_effect)
        plant = truth_robot(rf.robot, hidden)
    drv = SimDriver(plant, SimOptions(clamped=True),
                    start_q=np.array([1.2, *REFERENCE_POSE]))
    drv.calibration = rf.robot.calibration
    with drv:
        return _calib_report(args, _calibrate(args, drv, rf))


def _calibrate(args: argparse.Namespace, drv: Any, rf: Any, realtime: bool = False
               ) -> dict[str, Any]:
    """Run ``calib zero`` or ``calib signs`` on an open driver; a refusal is an error."""
    from hopper_rt.bringup.zeroing import calib_signs, calib_zero
    from hopper_rt.core.errors import SafetyTrip

    run = calib_zero if args.what == "zero" else calib_signs
    try:
        return run(drv, rf, realtime=realtime, handle_signals=realtime)
    except SafetyTrip as err:
        raise CalibrationError(f"hopper calib {args.what}: refused: {err}") from None


def _calib_report(args: argparse.Namespace, res: dict[str, Any]) -> int:
    """Print (and with --write store) a calibration result."""
    from hopper_rt.app.common import emit

    table = {k: res[k] for k in ("zero_hip_rad", "zero_knee_rad", "sign_hip", "sign_knee")}
    if args.write:
        from hopper_rt.calib.modelfile import replace_table

        replace_table(args.model, "calibration", table)
        res["written"] = args.model
    text = f"hopper calib {args.what}: " + ", ".join(f"{k} {v:.5g}" if isinstance(v, float)
                                                       else f"{k} {v}" for k, v in table.items())
    if args.what == "signs":
        for j, r in res["joints"].items():
            text += (f"\n  {j}: moved {r['moved_rad']:+.4f} rad, model {r['expected_rad']:+.4f} "
                     f"rad, ratio {r['ratio']:.2f} -> sign {'ok' if r['sign_ok'] else 'FLIPPED'},"
                     f" gear ratio {'ok' if r['gear_ratio_ok'] else 'WRONG'}")
    if res.get("written"):
        text += f"\n  written to {res['written']} (backup .bak)"
    emit(args, res, text)
    return 0


def add_driver_args(p: argparse.ArgumentParser) -> None:
    """Add the hardware drivers' options, each from its driver (ADS, CAN).

    Shared by run, stage and calib; the driver modules are light to import (no numpy).
    """
    from hopper_rt.drivers import driver_class

    for name in ("ads", "can"):
        driver_class(name).add_args(p)


def add_mujoco_args(p: argparse.ArgumentParser, sensors: bool = True) -> None:
    """Add the MuJoCo rig's options (``hopper run --driver mujoco``, ``sim --engine mujoco``).

    :func:`hopper_rt.drivers.mujoco.kwargs_from_args` reads them; ``hopper sim`` has its own
    sensor options (``sensors=False``).
    """
    g = p.add_argument_group("MuJoCo (another engine as the rig)")
    g.add_argument("--mj-time-constant", type=float, default=0.005, metavar="S",
                   help="contact time constant, MuJoCo solref[0] (default 0.005 s)")
    g.add_argument("--mj-damping-ratio", type=float, default=1.0,
                   help="contact damping ratio, solref[1] (default 1)")
    g.add_argument("--mj-foot-radius", type=float, default=0.01, metavar="M",
                   help="radius of the sphere foot (default 0.01 m)")
    g.add_argument("--mj-friction", type=float, default=None,
                   help="foot friction coefficient (default: the robot file's)")
    g.add_argument("--mj-timestep", type=float, default=2e-4, metavar="S",
                   help="MuJoCo time step (default 0.0002 s: 5 sub-steps a period)")
    g.add_argument("--mj-integrator", choices=("implicitfast", "RK4"), default="implicitfast",
                   help="MuJoCo's integrator (default implicitfast)")
    g.add_argument("--mj-clamped", action="store_true",
                   help="base welded to the world (hanging tests); reports the rail height")
    if not sensors:
        return
    g.add_argument("--mj-switch-threshold", type=float, default=20.0, metavar="N",
                   help="middle switch threshold; the three close at 0.75/1/1.25 times it")
    g.add_argument("--mj-bounce", type=float, default=0.0, metavar="S",
                   help="contact-switch bounce after each edge (default 0: none)")
    g.add_argument("--mj-no-noise", action="store_true", help="perfect sensors")
    g.add_argument("--mj-seed", type=int, default=0, help="seed of the noise and bounce")


def add_wait_arg(p: argparse.ArgumentParser) -> None:
    """How the loop waits for its next deadline."""
    p.add_argument("--wait", choices=("spin", "sleep"), default="spin",
                   help="spin: busy-wait (the loop's CPU never idles; best timing); sleep: sleep, "
                        "then spin the last 0.2 ms (frees the core between ticks)")


def add_commands(sub: Any) -> None:
    """Register run, bench, replay, faults, plc-sim, stage, calib and log."""
    from hopper_rt.app.common import add_output_args, add_robot_args

    r = sub.add_parser("run", help="the 1 kHz runtime on a driver (default: the simulated rig)",
                       description="The fixed-rate runtime on a driver: summary, log and plot "
                                   "in runs/run-<time>/.")
    add_robot_args(r)
    r.add_argument("--driver", choices=DRIVER_CHOICES, default="sim",
                   help="sim: the simulated rig (default); ads: Beckhoff PLC; can: moteus or "
                        "T-Motor servos; replay: a recorded log (--log); mujoco: the leg in "
                        "MuJoCo, another engine as the rig")
    r.add_argument("--target", type=float, default=None, metavar="M",
                   help="apex height [m] (default: the robot file's)")
    r.add_argument("--duration", type=float, default=5.0, metavar="S",
                   help="run time [s] (default %(default)s)")
    r.add_argument("--period", type=float, default=1e-3, metavar="S",
                   help="control period [s] (default %(default)s)")
    r.add_argument("--stage", default="ground", choices=STAGES,
                   help="safety limits of this bring-up stage (default %(default)s)")
    r.add_argument("--estimator", choices=("ballistic", "kalman"), default=None,
                   help="height estimator (default: the robot file's)")
    add_actuator_limits_arg(r, "(sim) ")
    r.add_argument("--fast", dest="realtime", action="store_false",
                   help="as fast as possible instead of real time (sim, replay; ads with "
                        "--sim-plc --plc-clock lockstep)")
    r.add_argument("--rt", action="store_true", help="request SCHED_FIFO (needs privileges)")
    add_wait_arg(r)
    r.add_argument("--no-csv", action="store_true",
                   help="log.bin only (long runs: the CSV takes about twice its space); "
                        "hopper log export LOG --to csv makes it later")
    r.add_argument("--log", default=None, metavar="LOG",
                   help="(replay) the log to feed: a log folder, CSV or CAN traffic (.blf)")
    r.add_argument("--resample", action="store_true",
                   help="(replay) resample an interchange CSV onto the control period (another "
                        "rate, gaps, uneven steps) instead of refusing it")
    add_driver_args(r)
    add_mujoco_args(r)
    r.add_argument("--sim-servos", action="store_true",
                   help="(can) simulated moteus servos on the bus (use --can-interface virtual)")
    r.add_argument("--sim-plc", action="store_true",
                   help="(ads) serve the emulated PLC from this process on 127.0.0.1 (as "
                        "hopper plc-sim does from its own)")
    r.add_argument("--plc-clock", choices=PLC_CLOCKS, default="sync",
                   help="(ads --sim-plc) the emulated PLC task's clock (see hopper plc-sim; "
                        "lockstep with --fast: a rehearsal as fast as possible)")
    add_output_args(r, "run")
    r.set_defaults(func=cmd_run, realtime=True)

    b = sub.add_parser("bench", help="measure tick timing, log cost, replay and simulator speed")
    add_robot_args(b)
    b.add_argument("--ticks", type=int, default=20000,
                   help="ticks of each timed loop, split over the interleaved rounds "
                        "(default %(default)s)")
    b.add_argument("--check", action="store_true",
                   help="only the preflight: a second of a trivial 1 kHz loop, and whether this "
                        "machine can hold 1 kHz now (exit code 1 if not)")
    add_output_args(b, "bench")
    b.set_defaults(func=cmd_bench)

    rp = sub.add_parser("replay", help="feed a recorded log through the tick pipeline")
    rp.add_argument("log", help="log folder, log.csv or interchange CSV")
    add_robot_args(rp)
    rp.add_argument("--realtime", action="store_true", help="replay at 1 kHz instead of fast")
    rp.add_argument("--stage", default="ground", choices=STAGES,
                    help="safety limits of this bring-up stage (default %(default)s)")
    rp.add_argument("--resample", action="store_true",
                    help="resample an interchange CSV onto the control period (another rate, "
                         "gaps, uneven steps) instead of refusing it")
    add_output_args(rp, "replay")
    rp.set_defaults(func=cmd_replay)

    fa = sub.add_parser("faults", help="run the fault-injection matrix on the simulated rig")
    add_robot_args(fa)
    fa.add_argument("--stage", action="append", default=None, choices=STAGES,
                    help="only this stage (repeatable; default: every stage, each with the "
                         "robot file's limits and trip action)")
    add_json_arg(fa)
    fa.set_defaults(func=cmd_faults)

    ps = sub.add_parser("plc-sim", help="emulated PLC (ADS test server + program + plant)")
    ps.add_argument("--robot", default="ghent", help="robot of the plant (default ghent)")
    ps.add_argument("--duration", type=float, default=0.0, metavar="S",
                    help="seconds to serve (0: until Ctrl-C; default %(default)s)")
    ps.add_argument("--clock", choices=PLC_CLOCKS, default="sync",
                    help="sync: one PLC cycle per PC command (free-running after 5 ms without "
                         "one); lockstep: one per command and none without; free: the PLC's "
                         "own 1 kHz clock")
    ps.add_argument("--tcp-port", type=int, default=ADS_TCP_PORT, metavar="PORT",
                    help=f"ADS/TCP port to serve on (default {ADS_TCP_PORT}; 0: an ephemeral "
                         "one, printed as 'ready PORT')")
    ps.add_argument("--watchdog-cycles", type=int, default=PLC_WATCHDOG_CYCLES, metavar="N",
                    help="heartbeat watchdog: PLC cycles without a new heartbeat (default "
                         "%(default)s)")
    add_json_arg(ps)
    ps.set_defaults(func=cmd_plc_sim)

    sg = sub.add_parser("stage", help="staged bring-up: position pattern and torque-trip test")
    sg.add_argument("stage", choices=STAGES, help="the bring-up stage (thesis 6.1.1-6.1.3)")
    add_robot_args(sg)
    sg.add_argument("--driver", default="sim", choices=("sim", "ads", "can"),
                    help="sim: the stage's simulated rig with a scripted pull; ads/can: the "
                         "bench, the operator pulls")
    add_driver_args(sg)
    sg.add_argument("--no-pull", action="store_true", help="no scripted pull (expect no trip)")
    add_output_args(sg, "stage")
    sg.set_defaults(func=cmd_stage)

    cb = sub.add_parser("calib", help="bench calibration: encoder zeros, signs and gear ratio")
    cb.add_argument("what", choices=("zero", "signs"),
                    help="zero: encoder offsets in the reference pose; signs: torque pulses, "
                         "sign and gear ratio per joint")
    add_robot_args(cb)
    cb.add_argument("--driver", default="sim", choices=("sim", "ads", "can"),
                    help="sim: the simulated hanging leg (default); ads/can: the bench")
    add_driver_args(cb)
    cb.add_argument("--write", action="store_true",
                    help="write the [calibration] table into --model FILE (comments and layout "
                         "kept; backup FILE.bak)")
    cb.add_argument("--sim-effect", action="append", default=None, metavar="NAME:k=v",
                    help="(sim) a hidden effect of the simulated plant, e.g. "
                         "encoder_offset:hip=0.02 (repeatable)")
    add_json_arg(cb)
    cb.set_defaults(func=cmd_calib)

    lg = sub.add_parser("log", help="log tools: export, TwinCAT Scope import")
    lsub = lg.add_subparsers(dest="log_command", required=True, metavar="TOOL")
    im = lsub.add_parser("import-scope", help="TwinCAT Scope CSV -> interchange CSV (pytcs)")
    im.add_argument("scope", help="the Scope View CSV export")
    im.add_argument("--map", default=None, metavar="COL=CHANNEL,...",
                    help="interchange column = Scope channel (default: the PLC reference names)")
    im.add_argument("--scale", default=None, metavar="COL=FACTOR,...",
                    help="multiply columns, e.g. q_hip=0.0526315 for a motor-side channel")
    im.add_argument("--hanging", type=float, default=None, metavar="M",
                    help="the base was clamped at M metres (a hanging test): writes a constant "
                         "q_rail, which marks the log as hanging for compare and diagnose")
    im.add_argument("-o", "--output", required=True, metavar="FILE.csv",
                    help="the interchange CSV to write")
    add_json_arg(im)
    im.set_defaults(func=cmd_log_import_scope)
    ex = lsub.add_parser("export", help="export a log to CSV, Parquet or MCAP (Foxglove)")
    ex.add_argument("log", help="log folder (log.bin after a crash too), log.csv or "
                                "interchange CSV")
    ex.add_argument("--to", choices=("csv", "parquet", "mcap"), required=True,
                    help="format: every channel of the log in each")
    ex.add_argument("-o", "--output", default=None, metavar="FILE",
                    help="file to write (default LOG/export.<format>)")
    add_json_arg(ex)
    ex.set_defaults(func=cmd_log_export)
