"""``applefit bench ros``: throughput of ``applefit run`` and latency/load of the live nodes.

- ``run``: frames/s of ``applefit run`` on a 640x480 synthetic bag (all outputs written),
  with the bundled detection models (``--masks model``, default) or ground-truth masks.
- ``latency``: bag_player (restamped to wall-clock time) -> apple_estimator -> apple_receiver;
  latency = receipt time of ``~/apples_json`` - image stamp; median and p95.
- ``soak``: the same at 30 FPS input, looping, for ``--duration`` seconds (300 for the
  5-minute check): estimator memory (RSS) over time and dropped frames.

The nodes run as subprocesses (this library never imports ROS) with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a ROS_DOMAIN_ID chosen here.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from applefit.errors import AppleFitError

ROOT = Path(__file__).resolve().parents[2]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--mode", choices=("run", "latency", "soak", "all"), default="all")
    parser.add_argument("--masks", choices=("model", "gt"), default="model",
                        help="model: bundled detection models (default); gt: ground-truth masks")
    parser.add_argument("--bag", type=Path, default=None, help="use this bag instead of writing a synthetic one")
    parser.add_argument("--renderer", choices=("treerow", "spheres"), default="treerow")
    parser.add_argument("--frames", type=int, default=40, help="frames of the synthetic bag (default 40)")
    parser.add_argument("--latency-s", type=float, default=15.0, help="duration of the latency run, s")
    parser.add_argument("--latency-fps", type=float, default=15.0, help="input rate of the latency run")
    parser.add_argument("--duration", type=float, default=30.0, help="soak duration, s (300 for the 5-minute check)")
    parser.add_argument("--soak-fps", type=float, default=30.0)
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="an apple_estimator parameter for the latency and soak runs (repeatable), "
                             "e.g. prefer_fresh:=false")
    parser.add_argument("--qos", choices=("reliable", "best_effort"), default="reliable",
                        help="estimator subscription reliability (the player publishes reliable)")
    parser.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: from the pid, 1..100)")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    parser.add_argument("--keep", type=Path, default=None, help="keep the work files in this directory")


def _bag(args: argparse.Namespace, work: Path, fps: float, name: str) -> Path:
    if args.bag is not None:
        return Path(args.bag)
    from applefit.synth.bag import write_synthetic_bag

    path = work / f"{name}.mcap"
    if not path.exists():
        print(f"bench ros: writing a {args.frames}-frame 640x480 synthetic bag ({args.renderer}, {fps:g} fps)",
              file=sys.stderr)
        write_synthetic_bag(path, frames=args.frames, fps=fps, renderer=args.renderer, seed=1)
    return path


def bench_run(args: argparse.Namespace, work: Path) -> dict[str, Any]:
    from applefit.pipeline import run_bag

    bag = _bag(args, work, 15.0, "bench15")
    out: dict[str, Any] = {}
    # Warm-up (imports, model sessions, allocator) so the first timed run is not penalised.
    run_bag(bag, work / "run_warmup", mode=args.masks, progress=False, max_frames=5)
    for label, images in (("all outputs", True), ("no images", False)):
        cpu0 = _cpu_s()
        s = run_bag(bag, work / f"run_{int(images)}", mode=args.masks, progress=False, images=images)
        cpu = _cpu_s() - cpu0
        # CPU seconds per frame do not depend on what else the machine runs: frames/s on an
        # otherwise idle machine is at most cores / cpu_s_per_frame.
        out[label] = {"frames": s.frames, "seconds": round(s.seconds, 3), "frames_per_s": round(s.frames_per_s, 2),
                      "cpu_s_per_frame": round(cpu / max(s.frames, 1), 4), "apples": s.apples,
                      "unique_apples": s.unique_apples}
    return out


def _cpu_s() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain), PYTHONUNBUFFERED="1",
               PYTHONPATH=str(ROOT) + os.pathsep + env.get("PYTHONPATH", ""))
    return env


def _node(module: str, params: dict[str, Any], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", module, "--ros-args", "--params-file", str(ROOT / "config" / "ros.yaml")]
    for k, v in params.items():
        cmd += ["-p", f"{k}:={str(v).lower() if isinstance(v, bool) else v}"]
    with log.open("w") as fh:
        return subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=fh, stderr=subprocess.STDOUT)


def _params(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise AppleFitError(f"--param wants NAME:=VALUE, got {item!r}")
        out[name] = value
    return out


def _stop(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def bench_live(args: argparse.Namespace, work: Path, *, fps: float, duration_s: float, name: str,
               domain: int) -> dict[str, Any]:
    bag = _bag(args, work, fps, f"bench{int(fps)}")
    env = _env(domain)
    lat_csv = work / f"{name}_latency.csv"
    lat_csv.unlink(missing_ok=True)
    logs = {n: work / f"{name}_{n}.log" for n in ("est", "rx", "play")}
    est = _node("applefit_ros.apple_estimator", {"masks": args.masks, "stats_period_s": 5.0,
                                          "qos_reliability": args.qos, **_params(args.param)}, env, logs["est"])
    rx = _node("applefit_ros.apple_receiver", {"csv_path": work / f"{name}_apples.csv", "latency_csv": lat_csv}, env,
               logs["rx"])
    play = _node("applefit_ros.bag_player", {"bag": bag, "restamp": True, "loop": True, "wait_for_subscribers": 1,
                                      "wait_timeout_s": 60.0, "exit_when_done": False}, env, logs["play"])
    memory: list[tuple[float, float]] = []
    try:
        t0 = time.monotonic()
        # Wait for the first result (models loaded, topics matched), then measure for duration_s.
        while time.monotonic() - t0 < 90 and not (lat_csv.exists() and lat_csv.read_text().count("\n") >= 6):
            if est.poll() is not None:
                raise AppleFitError(f"apple_estimator exited: {logs['est'].read_text()[-2000:]}")
            time.sleep(0.2)
        t_start = time.monotonic()
        while time.monotonic() - t_start < duration_s:
            memory.append((time.monotonic() - t_start, _rss_mb(est.pid)))
            time.sleep(1.0)
    finally:
        for p in (play, est, rx):
            _stop(p)
    rows = np.atleast_1d(np.genfromtxt(lat_csv, delimiter=",", names=True))
    rows = rows[5:]  # the first results include start-up (model sessions, first allocations)
    if rows.size == 0:
        raise AppleFitError(f"no results received; estimator log: {logs['est'].read_text()[-2000:]}")
    lat = rows["latency_ms"]
    recv_s = (rows["received_ns"] - rows["received_ns"][0]) * 1e-9
    span = max(recv_s[-1], 1e-9)
    mem = np.array(memory) if memory else np.zeros((0, 2))
    slope = float(np.polyfit(mem[:, 0] / 60.0, mem[:, 1], 1)[0]) if len(mem) >= 3 else float("nan")
    frames_in = int(round(span * fps))
    return {
        "input_fps": fps, "seconds": round(float(span), 1), "results": int(rows.size),
        "output_fps": round(rows.size / span, 2),
        "latency_ms_median": round(float(np.median(lat)), 1), "latency_ms_p95": round(float(np.percentile(lat, 95)), 1),
        "latency_ms_max": round(float(lat.max()), 1),
        # Where the latency goes: waiting in the estimator's queue, then decoding + measuring.
        "queue_ms_median": round(float(np.nanmedian(rows["queue_ms"])), 1),
        "processing_ms_median": round(float(np.nanmedian(rows["processing_ms"])), 1),
        # Each stage of the estimator (transport, sync, queue, decode, detection, geometry, tracking, publishing).
        "stages_ms_median": _stage_medians(rows),
        "frames_published_approx": frames_in,
        # Frames the estimator received, paired, and dropped from its queue (it was behind).
        "frames_received": int(rows["color_in"].max() - rows["color_in"].min() + 1),
        "frames_paired": int(rows["pairs"].max() - rows["pairs"].min() + 1),
        "dropped": int(rows["dropped"].max() - rows["dropped"].min()),
        # Frames that never reached the estimator (best-effort QoS or a busy executor), from stamp gaps.
        "missed_before_node": int(rows["missed"].max() - rows["missed"].min()),
        "rss_mb_first": round(float(mem[0, 1]), 1) if len(mem) else None,
        "rss_mb_last": round(float(mem[-1, 1]), 1) if len(mem) else None,
        "rss_mb_max": round(float(mem[:, 1].max()), 1) if len(mem) else None,
        "rss_mb_per_min": round(slope, 2),
        # (seconds, MB) about every 10 s: memory over time.
        "rss_mb_over_time": [[round(float(t), 0), round(float(m), 1)] for t, m in mem[::10]],
    }


def _stage_medians(rows: np.ndarray) -> dict[str, float]:
    """Median ms of every ``<stage>_ms`` column of the receiver's latency CSV that has figures."""
    names = rows.dtype.names or ()
    out = {}
    for name in names:
        if not name.endswith("_ms") or name in ("latency_ms", "processing_ms"):
            continue
        values = rows[name][np.isfinite(rows[name])]
        if values.size:
            out[name[: -len("_ms")]] = round(float(np.median(values)), 1)
    return out


def run(args: argparse.Namespace) -> int:
    domain = args.domain_id if args.domain_id is not None else 1 + os.getpid() % 100
    results: dict[str, Any] = {"masks": args.masks, "renderer": args.renderer, "cpu_count": os.cpu_count(),
                               # Other work on the machine slows every figure: record how busy it was.
                               "load_average_start": [round(x, 2) for x in os.getloadavg()]}
    with tempfile.TemporaryDirectory(prefix="applefit_bench_ros_") as tmp:
        work = args.keep or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        if args.mode in ("run", "all"):
            results["run"] = bench_run(args, work)
            print(f"applefit run ({args.masks}): " + "; ".join(
                f"{k}: {v['frames_per_s']} frames/s, {1000 * v['cpu_s_per_frame']:.0f} ms CPU/frame "
                f"({v['frames']} frames)" for k, v in results["run"].items()))
        if args.mode in ("latency", "all"):
            r = results["latency"] = bench_live(args, work, fps=args.latency_fps, duration_s=args.latency_s,
                                                name="latency", domain=domain)
            print(f"node latency at {r['input_fps']:g} FPS in: median {r['latency_ms_median']} ms, "
                  f"p95 {r['latency_ms_p95']} ms ({r['results']} results, {r['dropped']} dropped; median "
                  f"{r['queue_ms_median']} ms queued + {r['processing_ms_median']} ms processing)")
            print("  where the time goes (median ms): "
                  + ", ".join(f"{k} {v}" for k, v in r["stages_ms_median"].items()))
        if args.mode in ("soak", "all"):
            r = results["soak"] = bench_live(args, work, fps=args.soak_fps, duration_s=args.duration,
                                             name="soak", domain=domain)
            print(f"soak {r['seconds']} s at {r['input_fps']:g} FPS in: {r['output_fps']} results/s, "
                  f"{r['dropped']} frames dropped, estimator RSS {r['rss_mb_first']} -> {r['rss_mb_last']} MB "
                  f"(max {r['rss_mb_max']}, {r['rss_mb_per_min']} MB/min), latency median {r['latency_ms_median']} ms "
                  f"p95 {r['latency_ms_p95']} ms")
    results["load_average_end"] = [round(x, 2) for x in os.getloadavg()]
    print(json.dumps(results, indent=2))
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0
