"""The rig commands: ``hopper run``, ``bench``, ``replay``, ``faults``, ``plc-sim``, ``stage``,
``calib zero|signs`` and ``log``: the runtime on a driver, bring-up, and the log tools.

Every loop here is the one tick pipeline (:func:`hopper_rt.runtime.pipeline.build_runtime`).
Each driver adds its own options (``add_args``) and builds itself from them (``from_args``);
the rehearsal peers (the emulated PLC, the simulated servos) travel with the driver in a
:class:`~hopper_rt.runtime.pipeline.Rig` and stop with it.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hopper_rt.logs.store import LOG_COLUMNS, LogWriter
from hopper_rt.runtime.bench import (
    BENCH_ROUNDS,
    BENCH_TARGETS,
    bench_floor,
    bench_loop,
    machine_floor,
    merged_stats,
)
from hopper_rt.runtime.loop import MonotonicClock, RunStats, realtime_setup, rt_throttled
from hopper_rt.runtime.pipeline import Rig, build_runtime, open_log, summarize_log

__all__ = ["add_commands", "make_rig"]

DRIVER_CHOICES = ("sim", "ads", "can", "replay")
"""What ``hopper run --driver`` offers (``replay`` also reads recorded CAN traffic)."""


def make_rig(args: argparse.Namespace, rf: Any, limits: Any) -> Rig:
    """The driver of ``--driver`` (not yet open) with what it needs around it: for a rehearsal
    the emulated PLC (``--sim-plc``, on an ephemeral port) or the simulated servos
    (``--sim-servos``), and the simulated plant's true rail state for the log.
    """
    from hopper_rt.drivers import driver_class

    name = args.driver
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
    return Rig(driver_class(name).from_args(args, rf, limits))


def _interrupt(signum: int, _frame: object) -> None:
    """SIGTERM/SIGHUP outside the loop: abort the setup like Ctrl-C (cleanly)."""
    raise KeyboardInterrupt(signal.Signals(signum).name)


@contextlib.contextmanager
def _stop_signals_interrupt() -> Any:
    """While a command sets up or winds down, SIGTERM and SIGHUP act like Ctrl-C (the loop
    itself handles all three: it stops like its end).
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
    """``hopper run`` on ads/can in real time: measure the machine's floor for a second first
    and say plainly (stderr) whether this machine can hold 1 kHz now.
    """
    if not args.realtime or args.driver not in ("ads", "can"):
        return None
    floor = machine_floor(rf, 1.0)
    print(f"hopper run: preflight: {floor['text']}", file=sys.stderr, flush=True)
    return floor


def cmd_run(args: argparse.Namespace) -> int:
    """hopper run: the fixed-rate runtime on a driver (exit code 1 when the supervisor
    latched).
    """
    from hopper_rt.app.common import emit, load_robot_args, out_folder, run_meta
    from hopper_rt.app.progress import Progress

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
                                              "warmup_ticks": runtime.warmup_ticks})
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
        simulated = args.driver == "sim" or bool(getattr(args, "sim_plc", False)
                                                 or getattr(args, "sim_servos", False))
        if (first is not None and first.code.name == "OVERRUN" and args.realtime
                and floor is None):
            floor = machine_floor(rf, 1.0)  # was it this machine? (the run is over)
        summary = summarize_log(folder, stats, sup, floor=floor, simulated=simulated)
    summary["driver"] = args.driver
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
             "  real-time        " + ", ".join(f"{k} {'on' if v else 'off'}"
                                               for k, v in stats.realtime.items()),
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
    """hopper bench: tick timing on the simulated rig, log cost, replay and simulator speed;
    ``--check``: the machine's floor alone (exit code 1 when it cannot hold 1 kHz).
    """
    from hopper_rt.app.common import emit, load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.core.sim import SimOptions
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
    results["bench_rounds"] = BENCH_ROUNDS
    # 2. log writer cost per row in the loop's process (background writer vs inline blocks)
    for mode, bg in (("log_writer_us_per_tick", True), ("log_writer_inline_us_per_tick", False)):
        w = LogWriter(tmp / f"logcost-{bg}", LOG_COLUMNS, {}, background=bg)
        n = 20000
        per = np.zeros(n)
        for i in range(n):
            t0 = time.perf_counter_ns()
            r = w.row()
            r[:] = 1.2345
            w.commit()
            per[i] = time.perf_counter_ns() - t0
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
             f"({results['missed_per_10k']} per 10k)",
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
             "  real-time         " + ", ".join(f"{k} {'on' if v else 'off'}"
                                               for k, v in results["realtime"].items()),
             "  targets           " + verdict]
    emit(args, results, "\n".join(lines))
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    """hopper replay LOG."""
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
    """The replay implementation (imported lazily)."""
    from hopper_rt.runtime.replay import replay_log

    return replay_log


def cmd_log_import_scope(args: argparse.Namespace) -> int:
    """hopper log import-scope SCOPE.csv -o log.csv."""
    from hopper_rt.logs.scope import DEFAULT_MAP, import_scope, parse_pairs

    try:
        mapping = {**DEFAULT_MAP, **parse_pairs(args.map, "map")}
        scales = {k: float(v) for k, v in parse_pairs(args.scale, "scale").items()}
    except ValueError as err:
        raise SystemExit(str(err)) from None
    out = import_scope(args.scope, args.output, mapping, scales)
    print(f"wrote {out}")
    return 0


def cmd_log_export(args: argparse.Namespace) -> int:
    """hopper log export LOG --to csv|parquet|mcap."""
    from hopper_rt.app.progress import Progress
    from hopper_rt.runtime.replay import export_log

    with Progress(f"export {args.to}") as prog:
        path = export_log(args.log, args.to, args.output, progress=prog)
    print(f"wrote {path}")
    return 0


def cmd_faults(args: argparse.Namespace) -> int:
    """hopper faults: the fault-injection matrix, on every stage with its shipped limits."""
    from hopper_rt.app.common import emit, load_robot_args
    from hopper_rt.app.progress import Progress
    from hopper_rt.bringup.fault_matrix import run_matrix
    from hopper_rt.safety.config import STAGES

    rf = load_robot_args(args)
    stages = tuple(args.stage) if args.stage else STAGES
    with Progress("faults") as prog:
        rows = run_matrix(rf, progress=prog, stages=stages)
    ok = all(r["passed"] for r in rows)
    lines = [f"hopper faults: {sum(r['passed'] for r in rows)}/{len(rows)} cases pass "
             f"({rf.robot.name}, stages {', '.join(stages)}, each with its trip action)"]
    for r in rows:
        lines.append(f"  {'PASS' if r['passed'] else 'FAIL'}  {r['stage']:<12} {r['trip_action']:<4}"
                     f" {r['case']:<30} -> {r['tripped'] or 'no trip'}"
                     + (f" after {r['latency_ticks']} tick(s)" if r["latency_ticks"] is not None
                        else "")
                     + (f" ({r['reaction_problem']})" if r["reaction_problem"] else ""))
    lines.append("  criteria: " + "; ".join(sorted({f"{r['trip_action']}: "
                                                   + r["criterion"].split("; ", 1)[-1]
                                                   for r in rows if r["expected"]})))
    emit(args, {"passed": ok, "cases": rows}, "\n".join(lines))
    return 0 if ok else 1


def cmd_stage(args: argparse.Namespace) -> int:
    """hopper stage STAGE."""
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
    """hopper calib zero|signs."""
    from hopper_rt.app.common import load_robot_args
    from hopper_rt.bringup.zeroing import CALIB_STAGE, REFERENCE_POSE, calib_signs, calib_zero
    from hopper_rt.core.sim import SimOptions
    from hopper_rt.drivers.sim import SimDriver

    rf = load_robot_args(args)
    run = calib_zero if args.what == "zero" else calib_signs
    if args.driver != "sim":
        with _stop_signals_interrupt():
            rig = make_rig(args, rf, rf.safety.stage(CALIB_STAGE))
            rig.driver.calibration = rf.robot.calibration
            try:
                with rig.driver:
                    res = run(rig.driver, rf, realtime=True, handle_signals=True)
            finally:
                rig.close()
        return _calib_report(args, res)
    plant = rf.robot
    if args.sim_effect:
        from hopper_rt.calib.synth import parse_effect_spec, truth_robot

        hidden = dict(parse_effect_spec(e) for e in args.sim_effect)
        plant = truth_robot(rf.robot, hidden)
    drv = SimDriver(plant, SimOptions(clamped=True), start_q=np.array([1.2, *REFERENCE_POSE]))
    drv.calibration = rf.robot.calibration
    with drv:
        res = run(drv, rf)
    return _calib_report(args, res)


def _calib_report(args: argparse.Namespace, res: dict[str, Any]) -> int:
    """Print (and with --write store) a calibration result."""
    from hopper_rt.app.common import emit

    table = {k: res[k] for k in ("zero_hip_rad", "zero_knee_rad", "sign_hip", "sign_knee")}
    if args.model and args.write:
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
    """The hardware drivers' options, each added by its driver (ADS, CAN), shared by run, stage
    and calib.
    """
    from hopper_rt.drivers import driver_class

    for name in ("ads", "can"):
        driver_class(name).add_args(p)


def add_wait_arg(p: argparse.ArgumentParser) -> None:
    """How the loop waits for its next deadline."""
    p.add_argument("--wait", choices=("spin", "sleep"), default="spin",
                   help="spin: busy-wait (the loop's CPU never idles; best timing); sleep: sleep, "
                        "then spin the last 0.2 ms (frees the core between ticks)")


def add_commands(sub: Any) -> None:
    """Register run, bench, replay, log, faults, stage, sweep and calib."""
    from hopper_rt.app.common import add_output_args, add_robot_args

    r = sub.add_parser("run", help="the 1 kHz runtime on a driver (default: the simulated rig)")
    add_robot_args(r)
    r.add_argument("--driver", choices=DRIVER_CHOICES, default="sim",
                   help="sim: the simulated rig; ads: the Ghent PLC; can: CAN servos; replay: "
                        "a recorded log or CAN traffic")
    r.add_argument("--target", type=float, default=None, metavar="M", help="apex height [m]")
    r.add_argument("--duration", type=float, default=5.0, metavar="S")
    r.add_argument("--period", type=float, default=1e-3, metavar="S", help="control period")
    r.add_argument("--stage", default="ground",
                   choices=("dummy", "one-actuator", "hanging", "ground"),
                   help="safety limits of this bring-up stage")
    r.add_argument("--estimator", choices=("ballistic", "kalman"), default=None)
    r.add_argument("--fast", dest="realtime", action="store_false",
                   help="(sim, replay) as fast as possible instead of real time")
    r.add_argument("--rt", action="store_true", help="request SCHED_FIFO (needs privileges)")
    add_wait_arg(r)
    r.add_argument("--no-csv", action="store_true",
                   help="log.bin only (long runs: the CSV takes about twice its space); "
                        "hopper log export LOG --to csv makes it later")
    from hopper_rt.drivers import driver_class

    for name in ("sim", "replay"):
        driver_class(name).add_args(r)
    add_driver_args(r)
    r.add_argument("--sim-servos", action="store_true",
                   help="(can) simulated moteus servos on the bus (use --can-interface virtual)")
    r.add_argument("--sim-plc", action="store_true",
                   help="(ads) serve the emulated PLC from this process on 127.0.0.1 (as "
                        "hopper plc-sim does from its own)")
    r.add_argument("--plc-clock", choices=("sync", "lockstep", "free"), default="sync",
                   help="(ads --sim-plc) the emulated PLC task's clock (see hopper plc-sim)")
    add_output_args(r, "run")
    r.set_defaults(func=cmd_run, realtime=True)

    b = sub.add_parser("bench", help="measure tick timing, log cost, replay and simulator speed")
    add_robot_args(b)
    b.add_argument("--ticks", type=int, default=20000)
    b.add_argument("--check", action="store_true",
                   help="only the preflight: a second of a trivial 1 kHz loop, and whether this "
                        "machine can hold 1 kHz now (exit code 1 if not)")
    add_output_args(b, "bench")
    b.set_defaults(func=cmd_bench)

    rp = sub.add_parser("replay", help="feed a recorded log through the tick pipeline")
    rp.add_argument("log", help="log folder, log.csv or interchange CSV")
    add_robot_args(rp)
    rp.add_argument("--realtime", action="store_true", help="replay at 1 kHz instead of fast")
    rp.add_argument("--stage", default="ground",
                    choices=("dummy", "one-actuator", "hanging", "ground"))
    rp.add_argument("--resample", action="store_true",
                    help="resample an interchange CSV onto the control period (another rate, "
                         "gaps, uneven steps) instead of refusing it")
    add_output_args(rp, "replay")
    rp.set_defaults(func=cmd_replay)

    fa = sub.add_parser("faults", help="run the fault-injection matrix on the simulated rig")
    add_robot_args(fa)
    fa.add_argument("--stage", action="append", default=None,
                    choices=("dummy", "one-actuator", "hanging", "ground"),
                    help="only this stage (repeatable; default: every stage, each with the "
                         "robot file's limits and trip action)")
    fa.add_argument("--json", action="store_true")
    fa.set_defaults(func=cmd_faults)

    ps = sub.add_parser("plc-sim", help="emulated PLC (ADS test server + program + plant)")
    ps.add_argument("--robot", default="ghent")
    ps.add_argument("--duration", type=float, default=0.0, help="seconds (0: until Ctrl-C)")
    from hopper_rt.drivers import plc_emulator

    plc_emulator.add_args(ps)
    ps.set_defaults(func=lambda a: plc_emulator.serve(
        a.robot, a.duration, clock=a.clock, port=a.tcp_port,
        watchdog_cycles=a.watchdog_cycles) or 0)

    sg = sub.add_parser("stage", help="staged bring-up: position pattern and torque-trip test")
    sg.add_argument("stage", choices=("dummy", "one-actuator", "hanging", "ground"))
    add_robot_args(sg)
    sg.add_argument("--driver", default="sim", choices=("sim", "ads", "can"),
                    help="sim: the stage's simulated rig with a scripted pull; ads/can: the "
                         "bench, the operator pulls")
    add_driver_args(sg)
    sg.add_argument("--no-pull", action="store_true", help="no scripted pull (expect no trip)")
    add_output_args(sg, "stage")
    sg.set_defaults(func=cmd_stage)

    cb = sub.add_parser("calib", help="bench calibration: encoder zeros, signs and gear ratio")
    cb.add_argument("what", choices=("zero", "signs"))
    add_robot_args(cb)
    cb.add_argument("--driver", default="sim", choices=("sim", "ads", "can"))
    add_driver_args(cb)
    cb.add_argument("--write", action="store_true", help="write [calibration] into --model FILE")
    cb.add_argument("--sim-effect", action="append", default=None, metavar="NAME:k=v",
                    help="(sim) a hidden effect of the simulated plant, e.g. "
                         "encoder_offset:hip=0.02")
    cb.add_argument("--json", action="store_true")
    cb.set_defaults(func=cmd_calib)

    lg = sub.add_parser("log", help="log tools")
    lsub = lg.add_subparsers(dest="log_command", required=True)
    im = lsub.add_parser("import-scope", help="TwinCAT Scope CSV -> interchange CSV (pytcs)")
    im.add_argument("scope")
    im.add_argument("--map", default=None, metavar="COL=CHANNEL,...",
                    help="interchange column = Scope channel (default: the PLC reference names)")
    im.add_argument("--scale", default=None, metavar="COL=FACTOR,...",
                    help="multiply columns, e.g. q_hip=0.0526315 for a motor-side channel")
    im.add_argument("-o", "--output", required=True)
    im.set_defaults(func=cmd_log_import_scope)
    ex = lsub.add_parser("export", help="export a log to CSV, Parquet or MCAP (Foxglove)")
    ex.add_argument("log")
    ex.add_argument("--to", choices=("csv", "parquet", "mcap"), required=True)
    ex.add_argument("-o", "--output", default=None)
    ex.set_defaults(func=cmd_log_export)
