"""Control-client timing: control-period jitter at 10 Hz with grounding running concurrently, and
policy inference time.

Set-up (all real): the simulator service process (``sgnav sim run``, real time, 10 Hz, 640x480 frames) on
a Zenoh peer, a ``sgnav serve`` process (lite backend) on loopback, and the control client in this process
posting every 5th frame to it while it runs the shipped SGNav policy.
Goals: p99 |period - 100 ms| <= 2 ms; inference <= 0.2 ms.

    .venv/bin/python benchmarks/bench_control.py [--steps 300] [--grounding http|inproc]
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

#: Goals of the issue (milliseconds).
JITTER_GOAL_MS = 2.0
INFERENCE_GOAL_MS = 0.2
DESCRIPTION = "Go to the magenta target point."


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_server(port: int) -> subprocess.Popen:
    import httpx

    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sgnav.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--backend",
            "lite",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise SystemExit("sgnav serve exited during start-up")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1.0).status_code == 200:
                return process
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise SystemExit("sgnav serve was not ready within 90 s")


def _percentiles(values_s: list[float]) -> tuple[float, float, float]:
    ms = np.asarray(values_s) * 1000.0
    return float(np.percentile(ms, 50)), float(np.percentile(ms, 99)), float(ms.max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300, help="Control steps to time (10 Hz: 30 s)")
    parser.add_argument("--grounding", choices=("http", "inproc"), default="http")
    parser.add_argument("--seed", type=int, default=0, help="Policy seed")
    args = parser.parse_args()

    import torch
    from rich.console import Console
    from rich.table import Table

    from control_client.client import ControlClient, ControlConfig
    from control_client.policies import load_policy, spaces_for
    from control_client.runner import PolicyRunner
    from services.bus import BusConfig

    torch.set_num_threads(1)
    console = Console()
    model = load_policy("sgnav", args.seed)

    # Inference alone: the fast runner against SB3's predict, same observations.
    runner = PolicyRunner(model)
    space = spaces_for("sgnav")[0]
    space.seed(0)
    observations = [space.sample() for _ in range(200)]
    for obs in observations[:20]:
        runner.act(obs)
    act_s, predict_s = [], []
    for i in range(5000):
        obs = observations[i % len(observations)]
        t0 = time.perf_counter()
        runner.act(obs)
        t1 = time.perf_counter()
        if i < 2000:
            model.predict(obs, deterministic=True)
        t2 = time.perf_counter()
        act_s.append(t1 - t0)
        if i < 2000:
            predict_s.append(t2 - t1)

    endpoint = f"tcp/127.0.0.1:{_port()}"
    # The simulator runs in its own process, as deployed: rendering 640x480 frames in this process would
    # compete with the control loop for the GIL.
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sgnav.cli",
            "sim",
            "run",
            "--mode",
            "realtime",
            "--task",
            "1",
            "--seed",
            "3",
            "--listen",
            endpoint,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    server = None
    try:
        if args.grounding == "http":
            port = _port()
            with console.status("starting sgnav serve (lite)..."):
                server = _start_server(port)
            grounding = f"http://127.0.0.1:{port}"
        else:
            grounding = "inproc"
        config = ControlConfig(
            description=DESCRIPTION,
            grounding=grounding,
            max_steps=args.steps,
            bus=BusConfig(connect=[endpoint]),
        )
        client = ControlClient(config, model=model)
        with console.status(f"running the control loop for {args.steps} steps at 10 Hz..."):
            stats = client.run()
    finally:
        sim.terminate()
        sim.wait(10)
        if server is not None:
            server.terminate()
            server.wait(10)

    periods = stats["periods_s"][5:]  # the first periods include connection set-up
    deviation = [abs(p - 0.1) for p in periods]
    table = Table(
        title=f"Control client timing ({len(periods)} periods at 10 Hz, grounding: {args.grounding})"
    )
    for column in ("measure", "p50 ms", "p99 ms", "max ms", "goal"):
        table.add_column(column, justify="right" if column != "measure" else "left")
    rows = [
        ("control period", _percentiles(periods), "100"),
        ("|period - 100 ms|", _percentiles(deviation), f"p99 <= {JITTER_GOAL_MS:g}"),
        ("policy inference (runner, in loop)", _percentiles(stats["act_s"]), f"<= {INFERENCE_GOAL_MS:g}"),
        ("policy inference (runner, alone)", _percentiles(act_s), f"<= {INFERENCE_GOAL_MS:g}"),
        ("SB3 predict(), alone (reference)", _percentiles(predict_s), ""),
    ]
    if stats["grounding_s"]:
        rows.append(
            (
                "grounding round trip (seen at the next step)",
                _percentiles(stats["grounding_s"]),
                "off the loop",
            )
        )
    for name, (p50, p99, top), goal in rows:
        table.add_row(name, f"{p50:.3f}", f"{p99:.3f}", f"{top:.3f}", goal)
    console.print(table)
    console.print(
        f"grounded frames {stats['grounded']}, grounding errors {stats['grounding_errors']}, "
        f"refreshes skipped while a request was in flight {stats['busy_refreshes']}, "
        f"safe stops {stats['safe_stops']}"
    )


if __name__ == "__main__":
    main()
