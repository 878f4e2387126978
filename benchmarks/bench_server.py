"""Load test of ``sgnav serve`` on loopback: throughput, p50/p99 latency, errors, server RSS per concurrency.

    .venv/bin/python benchmarks/bench_server.py [--concurrency 1,8,32] [--requests 1500] [--duration 10]
        [--backend lite] [--workers 1] [--body multipart|json] [--url http://127.0.0.1:8000]

Starts ``sgnav serve`` as a subprocess on a free loopback port (or targets ``--url``), then posts one
640x480 JPEG simulator frame (task 3, all distractors) with its description to ``POST /ground``, each
client in its own session, from ``c`` concurrent asyncio clients (httpx). Each level is bounded by a
request count and a time limit, after a warm-up. Server RSS (psutil, workers included) is read after
the warm-up and at the end. Goal with the lite backend on a 2-core machine: >= 150 requests/s and
p99 <= 50 ms at concurrency 8, zero errors, RSS growth < 10 %.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import json
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

#: Requests sent before measuring (prompt caches, allocator, connection pool).
WARMUP_REQUESTS = 40
GOAL_THROUGHPUT_RPS = 150.0
GOAL_P99_MS = 50.0
GOAL_CONCURRENCY = 8
GOAL_RSS_GROWTH = 0.10
READY_TIMEOUT_S = 120.0
#: Consecutive 200s from /readyz (each on a new connection) before the load starts.
READY_PROBES = 8


@dataclass
class Level:
    """Measurements at one concurrency."""

    concurrency: int
    latencies_ms: list[float] = field(default_factory=list)
    errors: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    server_cpu_s: float | None = None
    client_cpu_s: float = 0.0

    @property
    def requests(self) -> int:
        return len(self.latencies_ms) + sum(self.errors.values())

    def percentile(self, q: float) -> float:
        import numpy as np

        return float(np.percentile(self.latencies_ms, q)) if self.latencies_ms else float("nan")


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def frame_and_description() -> tuple[bytes, str]:
    """A 640x480 JPEG (quality 90) simulator frame of task 3 and that task's description."""
    import cv2

    from sim_service.camera import CameraConfig
    from sim_service.render import Renderer
    from sim_service.world import TASK_DESCRIPTIONS, build_scene

    scene = build_scene(3, "A", "all", seed=0)
    image, _ = Renderer(CameraConfig(width=640, height=480)).render(scene, scene.start_pose, 0.0)
    ok, buffer = cv2.imencode(
        ".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [int(cv2.IMWRITE_JPEG_QUALITY), 90]
    )
    assert ok, "JPEG encoding failed"
    return buffer.tobytes(), TASK_DESCRIPTIONS[3]


def request_body(kind: str, jpeg: bytes, description: str, session: str) -> tuple[bytes, dict[str, str]]:
    """One pre-encoded request (so the load generator spends little CPU per request)."""
    import httpx

    if kind == "json":
        body = {"image_b64": base64.b64encode(jpeg).decode(), "description": description, "session": session}
        return json.dumps(body).encode(), {"content-type": "application/json"}
    request = httpx.Request(
        "POST",
        "http://x/ground",
        files={"image": ("frame.jpg", jpeg, "image/jpeg")},
        data={"description": description, "session": session},
    )
    return request.read(), {"content-type": request.headers["content-type"]}


async def run_level(
    url: str,
    concurrency: int,
    bodies: list[tuple[bytes, dict]],
    count: int,
    duration_s: float,
    progress,
    warmup: int = 0,
) -> Level:
    """``count`` requests (or ``duration_s`` seconds, whichever ends first) from ``concurrency`` clients."""
    import httpx

    level = Level(concurrency)
    limits = httpx.Limits(max_connections=concurrency, max_keepalive_connections=concurrency)
    total = warmup + count
    issued = 0
    task = progress.add_task(f"c={concurrency}", total=count) if warmup == 0 else None
    async with httpx.AsyncClient(base_url=url, limits=limits, timeout=30) as client:
        deadline = time.perf_counter() + duration_s

        async def worker(index: int) -> None:
            nonlocal issued
            content, headers = bodies[index % len(bodies)]
            while issued < total and time.perf_counter() < deadline:
                issued += 1
                started = time.perf_counter()
                try:
                    response = await client.post("/ground", content=content, headers=headers)
                    outcome = "ok" if response.status_code == 200 else f"HTTP {response.status_code}"
                except httpx.HTTPError as error:
                    outcome = type(error).__name__
                if outcome == "ok":
                    level.latencies_ms.append((time.perf_counter() - started) * 1e3)
                else:
                    level.errors[outcome] = level.errors.get(outcome, 0) + 1
                if task is not None:
                    progress.advance(task)

        started, cpu_started = time.perf_counter(), time.process_time()
        await asyncio.gather(*(worker(i) for i in range(concurrency)))
        level.wall_s = time.perf_counter() - started
        level.client_cpu_s = time.process_time() - cpu_started
    return level


def server_cpu_s(pid: int) -> float:
    """User + system CPU seconds of the server process and its workers so far."""
    import psutil

    process = psutil.Process(pid)
    total = 0.0
    for member in [process, *process.children(recursive=True)]:
        times = member.cpu_times()
        total += times.user + times.system
    return total


def server_rss_mb(pid: int) -> float:
    """Resident memory of the server process and its workers, MiB."""
    import psutil

    process = psutil.Process(pid)
    members = [process, *process.children(recursive=True)]
    return sum(p.memory_info().rss for p in members if p.is_running()) / 2**20


def start_server(args: argparse.Namespace, port: int) -> subprocess.Popen:
    sgnav = str(Path(sys.executable).with_name("sgnav"))
    command = [
        sgnav,
        "serve",
        "--port",
        str(port),
        "--backend",
        args.backend,
        "--workers",
        str(args.workers),
        "--log-level",
        "warning",
    ]
    if args.max_concurrency:
        command += ["--max-concurrency", str(args.max_concurrency)]
    if args.config:
        command += ["--config", str(args.config)]
    return subprocess.Popen(command)


def wait_ready(url: str, process: subprocess.Popen | None) -> None:
    import httpx

    deadline = time.monotonic() + READY_TIMEOUT_S
    ready = 0
    while time.monotonic() < deadline:
        if process is not None and process.poll() is not None:
            raise SystemExit(f"sgnav serve exited with code {process.returncode}")
        try:
            ready = ready + 1 if httpx.get(f"{url}/readyz", timeout=2).status_code == 200 else 0
        except httpx.TransportError:
            ready = 0
        if ready >= READY_PROBES:  # fresh connections: with --workers, every worker answered
            return
        time.sleep(0.05 if ready else 0.2)
    raise SystemExit(f"{url} did not become ready in {READY_TIMEOUT_S:.0f} s")


def report(levels: list[Level], rss: tuple[float, float] | None, backend: str) -> bool:
    """Print the table and the goal checks; True if every goal is met."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"POST /ground, 640x480 JPEG, backend {backend}")
    columns = (
        "concurrency",
        "requests",
        "req/s",
        "p50 ms",
        "p99 ms",
        "errors",
        "server CPU ms/req",
        "client CPU ms/req",
    )
    for column in columns:
        table.add_column(column, justify="right")
    for level in levels:
        throughput = len(level.latencies_ms) / level.wall_s if level.wall_s else 0.0
        errors = ", ".join(f"{k} x{v}" for k, v in level.errors.items()) or "0"
        cpu = (
            f"{level.server_cpu_s * 1e3 / level.requests:.2f}"
            if level.server_cpu_s and level.requests
            else "-"
        )
        client = f"{level.client_cpu_s * 1e3 / level.requests:.2f}" if level.requests else "-"
        table.add_row(
            str(level.concurrency),
            str(level.requests),
            f"{throughput:.1f}",
            f"{level.percentile(50):.1f}",
            f"{level.percentile(99):.1f}",
            errors,
            cpu,
            client,
        )
    console = Console()
    console.print(table)
    ok = True
    if rss is not None:
        growth = (rss[1] - rss[0]) / rss[0]
        console.print(
            f"server RSS: {rss[0]:.0f} MiB after warm-up -> {rss[1]:.0f} MiB at the end ({growth:+.1%})"
        )
        ok &= growth < GOAL_RSS_GROWTH
    goal = next((lv for lv in levels if lv.concurrency == GOAL_CONCURRENCY), None)
    if goal is not None and backend == "lite":
        throughput = len(goal.latencies_ms) / goal.wall_s
        checks = {
            f"throughput >= {GOAL_THROUGHPUT_RPS:.0f} req/s at c={GOAL_CONCURRENCY}": throughput
            >= GOAL_THROUGHPUT_RPS,
            f"p99 <= {GOAL_P99_MS:.0f} ms at c={GOAL_CONCURRENCY}": goal.percentile(99) <= GOAL_P99_MS,
            "zero errors": all(not lv.errors for lv in levels),
        }
        if rss is not None:
            checks[f"RSS growth < {GOAL_RSS_GROWTH:.0%}"] = (rss[1] - rss[0]) / rss[0] < GOAL_RSS_GROWTH
        for name, passed in checks.items():
            console.print(f"  {'met ' if passed else 'MISSED'}  {name}")
        ok &= all(checks.values())
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--concurrency", default="1,8,32", help="comma-separated client counts")
    parser.add_argument("--requests", type=int, default=1500, help="requests per level (upper bound)")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per level (upper bound)")
    parser.add_argument("--backend", default="lite", choices=("lite", "hf"))
    parser.add_argument("--workers", type=int, default=1, help="sgnav serve --workers")
    parser.add_argument(
        "--max-concurrency", type=int, default=0, help="sgnav serve --max-concurrency (0: default)"
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="sgnav serve --config (Server/GroundingConfig)"
    )
    parser.add_argument("--body", default="multipart", choices=("multipart", "json"))
    parser.add_argument("--url", default=None, help="benchmark a running server instead of starting one")
    parser.add_argument(
        "--pid", type=int, default=0, help="with --url: the server's process id (CPU and RSS)"
    )
    args = parser.parse_args()
    levels_wanted = [int(c) for c in args.concurrency.split(",") if c.strip()]

    from rich.progress import Progress

    jpeg, description = frame_and_description()
    process = None
    url = args.url
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        process = start_server(args, port)
    pid = process.pid if process is not None else args.pid
    try:
        wait_ready(url, process)
        bodies = [request_body(args.body, jpeg, description, f"bench{i}") for i in range(max(levels_wanted))]
        levels: list[Level] = []
        with Progress() as progress:
            asyncio.run(run_level(url, max(levels_wanted), bodies, 0, 60.0, progress, warmup=WARMUP_REQUESTS))
            rss_before = server_rss_mb(pid) if pid else None
            for concurrency in levels_wanted:
                cpu_before = server_cpu_s(pid) if pid else 0.0
                level = asyncio.run(
                    run_level(url, concurrency, bodies, args.requests, args.duration, progress)
                )
                if pid:
                    level.server_cpu_s = server_cpu_s(pid) - cpu_before
                levels.append(level)
            rss_after = server_rss_mb(pid) if pid else None
        rss = (rss_before, rss_after) if rss_before is not None and rss_after is not None else None
        met = report(levels, rss, args.backend)
    finally:
        if process is not None:
            process.terminate()
            process.wait(30)
    sys.exit(0 if met else 1)


if __name__ == "__main__":
    main()
