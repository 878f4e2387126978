"""Memory ceiling of ``sgnav serve`` under hostile, valid requests: idle RSS, peak RSS per attack, ceiling.

    .venv/bin/python benchmarks/bench_hostile.py [--backend lite] [--concurrency 2] [--url URL --pid PID]

Starts ``sgnav serve`` on a free loopback port (or measures ``--url``/``--pid``), waits until it is warm, and
reads its idle RSS. Then each attack runs on its own, every request within the documented limits (4096x4096
pixels, 16 MiB bodies, 16 frames a batch, 2000-character descriptions), and the server's peak RSS during it
is read from the kernel's high-water mark (``VmHWM`` in ``/proc/PID/status``, reset before each attack
through ``/proc/PID/clear_refs``), so no spike between two samples is missed:

* the largest frame as a 16-bit RGBA PNG (flat-coloured, about 160 KB on the wire), and as a q90 JPEG;
* a batch of 16 such PNGs (multipart) and of 16 such JPEGs (JSON, base64);
* ``--concurrency`` clients each posting the largest frame at once, the largest frames in a loop;
* 4096 sessions with 2000-character descriptions (the session cap), a 16 MiB JSON body, deep JSON,
  200 slow connections that never finish their request head.

The goal (issue 16): peak RSS <= 1.5 x idle RSS + one decoded maximum-size frame (4096 x 4096 x 3 bytes,
``services.images.MAX_DECODED_BYTES``), for every attack, and the server still answers ``/ground`` after.
Each row also says how many requests got which status. The load average is printed beside the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench_server import free_port, wait_ready  # noqa: E402

MIB = 2**20
DESCRIPTION = "the yellow patrol boat"


@dataclass
class Attack:
    name: str
    peak_mib: float = 0.0
    after_mib: float = 0.0
    seconds: float = 0.0
    statuses: dict[str, int] = field(default_factory=dict)


def memory_mib(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of ``pid`` in MiB."""
    values = {}
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith(("VmRSS:", "VmHWM:")):
                values[line.split(":")[0]] = int(line.split()[1]) / 1024
    return values["VmRSS"], values["VmHWM"]


def reset_peak(pid: int) -> None:
    """Set the kernel's high-water mark of ``pid`` to its current RSS (Linux >= 4.0)."""
    with open(f"/proc/{pid}/clear_refs", "w") as clear:
        clear.write("5")


def largest_frames() -> tuple[bytes, bytes]:
    """The largest frame (4096x4096) as a flat-coloured 16-bit RGBA PNG and as a q90 JPEG."""
    import cv2
    import numpy as np

    from tests.test_server_support import harbour_frame

    frame = harbour_frame(4096, 4096)
    bgr = np.ascontiguousarray(frame[:, :, ::-1])
    rgba16 = np.dstack([bgr.astype(np.uint16) * 257, np.full(frame.shape[:2], 65535, np.uint16)])
    ok_png, png = cv2.imencode(".png", rgba16)
    ok_jpeg, jpeg = cv2.imencode(".jpg", bgr, [int(cv2.IMWRITE_JPEG_QUALITY), 90])
    assert ok_png and ok_jpeg
    return png.tobytes(), jpeg.tobytes()


def tally(attack: Attack, status: int | str) -> None:
    attack.statuses[str(status)] = attack.statuses.get(str(status), 0) + 1


async def post_all(
    url: str, requests: list[dict], concurrency: int, attack: Attack, timeout_s: float = 600
) -> None:
    import httpx

    limits = httpx.Limits(max_connections=concurrency)
    async with httpx.AsyncClient(base_url=url, timeout=timeout_s, limits=limits) as client:
        queue = list(requests)

        async def worker() -> None:
            while queue:
                request = queue.pop()
                try:
                    response = await client.request(**request)
                    tally(attack, response.status_code)
                except httpx.HTTPError as error:
                    tally(attack, type(error).__name__)

        await asyncio.gather(*(worker() for _ in range(concurrency)))


def slow_heads(url: str, count: int, attack: Attack, hold_s: float) -> None:
    host, port = url.removeprefix("http://").split(":")
    sockets = []
    for _ in range(count):
        try:
            sock = socket.create_connection((host, int(port)))
            sock.sendall(b"POST /ground HTTP/1.1\r\nHost: x\r\n")
            sockets.append(sock)
        except OSError as error:
            tally(attack, type(error).__name__)
    time.sleep(hold_s)
    closed = 0
    for sock in sockets:
        sock.setblocking(False)
        try:
            closed += sock.recv(1) == b""
        except BlockingIOError:
            pass
        except OSError:
            closed += 1
        sock.close()
    tally(attack, f"closed by server {closed}/{len(sockets)}")


def attacks(png: bytes, jpeg: bytes, concurrency: int) -> list[tuple[str, object]]:
    """(name, requests or "slow") of every attack, in order."""

    def multipart(images: list[bytes], path: str, **fields: str) -> dict:
        files = [("image", (f"{i}.img", data, "application/octet-stream")) for i, data in enumerate(images)]
        return {"method": "POST", "url": path, "files": files, "data": {"description": DESCRIPTION, **fields}}

    def json_body(path: str, body: object, method: str = "POST") -> dict:
        return {"method": method, "url": path, "json": body}

    def raw_json(path: str, content: bytes) -> dict:
        return {
            "method": "POST",
            "url": path,
            "content": content,
            "headers": {"content-type": "application/json"},
        }

    jpeg_b64 = base64.b64encode(jpeg).decode()
    description = ("boat " * 400)[:1999]
    huge = b'{"image_b64": "' + b"A" * (16 * MIB - 40) + b'"}'
    hostile_json = [b"[" * 100_000 + b"]" * 100_000, b'{"image_b64": ' + b"9" * 5000 + b"}"] * 100
    return [
        ("4096x4096 16-bit RGBA PNG, /ground", [multipart([png], "/ground")]),
        (
            "4096x4096 JPEG q90, /ground (JSON)",
            [json_body("/ground", {"image_b64": jpeg_b64, "description": DESCRIPTION})],
        ),
        ("16 x 16-bit RGBA PNG, /ground/batch", [multipart([png] * 16, "/ground/batch", session="hostile")]),
        (
            "16 x JPEG, /ground/batch (JSON)",
            [
                json_body(
                    "/ground/batch", {"items": [{"image_b64": jpeg_b64}] * 16, "description": DESCRIPTION}
                )
            ],
        ),
        (
            f"{concurrency * 4} x PNG, {concurrency} clients at once",
            [multipart([png], "/ground") for _ in range(concurrency * 4)],
        ),
        (
            "4096 sessions x 2000-char descriptions",
            [
                json_body(
                    f"/sessions/flood{i}/description", {"description": description + str(i % 10)}, "PUT"
                )
                for i in range(4096)
            ],
        ),
        ("16 MiB JSON body (one huge string)", [raw_json("/ground", huge)]),
        ("deep JSON and 5000-digit numbers x 200", [raw_json("/ground", body) for body in hostile_json]),
        ("200 slow connections (head never ends)", "slow"),
    ]


def report(idle_mib: float, rows: list[Attack], backend: str, decoded_mib: float) -> bool:
    from rich.console import Console
    from rich.table import Table

    ceiling = 1.5 * idle_mib + decoded_mib
    load = ", ".join(f"{v:.2f}" for v in os.getloadavg())
    table = Table(
        title=f"sgnav serve --backend {backend}: peak RSS under hostile, valid requests (load average {load})"
    )
    for column in ("attack", "s", "answers", "peak RSS MiB", "after MiB", "within ceiling"):
        table.add_column(column, justify="left" if column in ("attack", "answers") else "right")
    ok = True
    for row in rows:
        within = row.peak_mib <= ceiling
        ok &= within
        answers = ", ".join(f"{k} x{v}" for k, v in sorted(row.statuses.items()))
        table.add_row(
            row.name,
            f"{row.seconds:.1f}",
            answers,
            f"{row.peak_mib:.0f}",
            f"{row.after_mib:.0f}",
            "yes" if within else "NO",
        )
    console = Console(width=max(150, Console().width))
    console.print(table)
    console.print(
        f"idle RSS {idle_mib:.0f} MiB; ceiling 1.5 x idle + one decoded 4096x4096x3 frame "
        f"({decoded_mib:.0f} MiB) "
        f"= {ceiling:.0f} MiB; highest peak {max(r.peak_mib for r in rows):.0f} MiB; load average {load} "
        f"on {os.cpu_count()} CPUs"
    )
    return ok


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="lite", choices=("lite", "hf"))
    parser.add_argument(
        "--concurrency", type=int, default=2, help="clients posting the largest frame at once"
    )
    parser.add_argument("--url", default=None, help="measure a running server instead of starting one")
    parser.add_argument("--pid", type=int, default=0, help="with --url: the server's process id")
    args = parser.parse_args()

    from services.images import MAX_DECODED_BYTES

    png, jpeg = largest_frames()
    process = None
    url, pid = args.url, args.pid
    if url is None:
        port = free_port()
        url = f"http://127.0.0.1:{port}"
        sgnav = str(Path(sys.executable).with_name("sgnav"))
        command = [sgnav, "serve", "--port", str(port), "--backend", args.backend, "--log-level", "error"]
        process = subprocess.Popen(command)
        pid = process.pid
    try:
        wait_ready(url, process)
        import httpx

        with httpx.Client(base_url=url, timeout=120) as client:  # warm: prompts compiled, allocator settled
            small = base64.b64encode(open_small_frame()).decode()
            for index in range(20):
                client.post(
                    "/ground",
                    json={"image_b64": small, "description": DESCRIPTION, "session": f"warm{index}"},
                )
        time.sleep(1.0)
        idle_mib, _ = memory_mib(pid)
        rows = []
        for name, requests in attacks(png, jpeg, args.concurrency):
            attack = Attack(name)
            reset_peak(pid)
            started = time.perf_counter()
            if requests == "slow":
                slow_heads(url, 200, attack, hold_s=12.0)
            else:
                concurrency = args.concurrency if "at once" in name else (8 if len(requests) > 50 else 1)
                asyncio.run(post_all(url, requests, concurrency, attack))
            attack.seconds = time.perf_counter() - started
            attack.after_mib, attack.peak_mib = memory_mib(pid)
            rows.append(attack)
        with httpx.Client(base_url=url, timeout=60) as client:
            after = client.post("/ground", json={"image_b64": small, "description": DESCRIPTION})
            ready = client.get("/readyz").status_code
        met = report(idle_mib, rows, args.backend, MAX_DECODED_BYTES / MIB)
        print(f"after the attacks: /ground {after.status_code}, /readyz {ready}")
        met &= after.status_code == 200 and ready == 200
    finally:
        if process is not None:
            process.terminate()
            process.wait(30)
    sys.exit(0 if met else 1)


def open_small_frame() -> bytes:
    """A 640x480 PNG of the test harbour scene."""
    from tests.test_server_support import encode, harbour_frame

    return encode(harbour_frame())


if __name__ == "__main__":
    main()
