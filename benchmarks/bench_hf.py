"""Speed of the ``hf`` backend with full-size GroundingDINO-tiny (Swin-T) and CLIP ViT-B/32.

No weights are downloaded: both models are built from their published configurations with random
weights, which costs the same compute as the released checkpoints. They are saved to a work
directory and loaded back through the backend's own ``from_pretrained`` path.

Reported in one run (median over iterations, milliseconds):
  * fused: one GroundingDINO pass over P+ and P- together (what the backend does);
  * two passes: P+ then P- separately (what the paper's code does), and the ratio;
  * per stage: detect, verify (CLIP on the candidate crops, text features cached), embed_text.

Usage:
    python benchmarks/bench_hf.py [--iterations 3] [--threads 1] [--width 640 --height 480]
"""

from __future__ import annotations

import argparse
import statistics
import string
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

#: A typical description's prompt sets: P+ from its wording and templates, P- from the harbour
#: distractor vocabulary (what the prompt builder produces for "the yellow patrol boat").
POSITIVE = ("the yellow patrol boat", "yellow patrol boat", "yellow boat", "yellow vessel")
NEGATIVE = (
    "red buoy",
    "green buoy",
    "white buoy",
    "black buoy",
    "pier",
    "dock",
    "mooring post",
    "harbour wall",
    "sailboat",
    "tanker ship",
    "wave",
    "wake",
    "seagull",
    "channel marker",
)
#: Candidate boxes the verifier scores per frame (pixels in the benchmark frame).
VERIFY_BOXES = 8
#: BERT vocabulary size of bert-base-uncased, GroundingDINO's text encoder.
BERT_VOCAB_SIZE = 30522


def _bert_vocab() -> list[str]:
    """A bert-base-sized vocab with the special tokens at BERT's ids and every prompt word whole."""
    words = sorted({w for phrase in POSITIVE + NEGATIVE for w in phrase.split()})
    fixed = {0: "[PAD]", 100: "[UNK]", 101: "[CLS]", 102: "[SEP]", 103: "[MASK]", 1012: ".", 1029: "?"}
    pieces = iter([*words, *string.ascii_lowercase, *(f"##{c}" for c in string.ascii_lowercase)])
    vocab = []
    for index in range(BERT_VOCAB_SIZE):
        vocab.append(fixed.get(index) or next(pieces, None) or f"[unused{index}]")
    return vocab


def _clip_bpe() -> tuple[dict[str, int], list[str]]:
    """A CLIP BPE vocab and merges in which every prompt word is one token, as in CLIP's own."""
    vocab = {
        t: i
        for i, t in enumerate(["!", *string.ascii_lowercase, *(f"{c}</w>" for c in string.ascii_lowercase)])
    }
    merges: list[str] = []
    for word in sorted({w for phrase in POSITIVE + NEGATIVE for w in phrase.split()}):
        current = word[0]
        for position, char in enumerate(word[1:], start=1):
            piece = f"{char}</w>" if position == len(word) - 1 else char
            if f"{current} {piece}" not in merges:
                merges.append(f"{current} {piece}")
            current += piece
            vocab.setdefault(current, len(vocab))
    for special in ("<|startoftext|>", "<|endoftext|>"):
        vocab[special] = len(vocab)
    return vocab, merges


def build_models(root: Path) -> tuple[Path, Path]:
    """Save random-weight GroundingDINO-tiny and CLIP ViT-B/32 (with processors) under ``root``."""
    import torch
    from transformers import (
        BertConfig,
        BertTokenizer,
        CLIPConfig,
        CLIPModel,
        CLIPProcessor,
        CLIPTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
        GroundingDinoImageProcessorPil,
    )

    torch.manual_seed(0)
    dino_dir, clip_dir = root / "grounding-dino-tiny", root / "clip-vit-base-patch32"
    if not (dino_dir / "model.safetensors").is_file():
        dino_dir.mkdir(parents=True, exist_ok=True)
        (dino_dir / "vocab.txt").write_text("\n".join(_bert_vocab()) + "\n", encoding="utf-8")
        # IDEA-Research/grounding-dino-tiny: Swin-T backbone, BERT-base text encoder, 900 queries.
        config = GroundingDinoConfig(
            backbone_config=SwinConfig(
                embed_dim=96,
                depths=[2, 2, 6, 2],
                num_heads=[3, 6, 12, 24],
                window_size=7,
                image_size=224,
                out_features=["stage2", "stage3", "stage4"],
                out_indices=[2, 3, 4],
            ),
            text_config=BertConfig(vocab_size=BERT_VOCAB_SIZE),
        )
        GroundingDinoForObjectDetection(config).save_pretrained(dino_dir)
        GroundingDinoProcessor(
            image_processor=GroundingDinoImageProcessorPil(),
            tokenizer=BertTokenizer(vocab=str(dino_dir / "vocab.txt")),
        ).save_pretrained(dino_dir)
    if not (clip_dir / "model.safetensors").is_file():
        clip_dir.mkdir(parents=True, exist_ok=True)
        import json

        vocab, merges = _clip_bpe()
        (clip_dir / "vocab.json").write_text(json.dumps(vocab), encoding="utf-8")
        (clip_dir / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n", encoding="utf-8")
        tokenizer = CLIPTokenizer(vocab=str(clip_dir / "vocab.json"), merges=str(clip_dir / "merges.txt"))
        # openai/clip-vit-base-patch32: the CLIPConfig defaults (ViT-B/32 vision, 512-wide text, 512-d).
        config = CLIPConfig(
            text_config={
                "vocab_size": 49408,
                "bos_token_id": tokenizer.bos_token_id,
                "eos_token_id": tokenizer.eos_token_id,
                "pad_token_id": tokenizer.pad_token_id,
            }
        )
        CLIPModel(config).save_pretrained(clip_dir)
        CLIPProcessor(image_processor=CLIPImageProcessorPil(), tokenizer=tokenizer).save_pretrained(clip_dir)
    return dino_dir, clip_dir


def _frame(width: int, height: int, seed: int) -> np.ndarray:
    """A deterministic harbour-like frame: sky, water and a few coloured hulls."""
    rng = np.random.default_rng(seed)
    frame = np.zeros((height, width, 3), dtype=np.uint8)
    horizon = height // 3
    frame[:horizon] = (150, 190, 230)
    frame[horizon:] = (30, 70, 110)
    frame[horizon:] += rng.integers(0, 20, (height - horizon, width, 1), dtype=np.uint8)
    for colour in ((230, 200, 30), (200, 30, 30), (240, 240, 240)):
        x, y = int(rng.integers(0, width - 80)), int(rng.integers(horizon, height - 40))
        frame[y : y + 30, x : x + 70] = colour
    return frame


def _boxes(width: int, height: int, count: int, seed: int) -> list[tuple[float, float, float, float]]:
    rng = np.random.default_rng(seed)
    boxes = []
    for _ in range(count):
        w, h = float(rng.uniform(12, width / 4)), float(rng.uniform(8, height / 4))
        x, y = float(rng.uniform(0, width - w)), float(rng.uniform(0, height - h))
        boxes.append((x, y, x + w, y + h))
    return boxes


def _median_ms(run: Callable[[], object], iterations: int, label: str, progress) -> list[float]:
    times = []
    task = progress.add_task(label, total=iterations)
    for _ in range(iterations):
        start = time.perf_counter()
        run()
        times.append((time.perf_counter() - start) * 1000.0)
        progress.advance(task)
    return times


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--iterations", type=int, default=3, help="timed repetitions per row (after one warm-up)"
    )
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--width", type=int, default=640, help="frame width, pixels")
    parser.add_argument("--height", type=int, default=480, help="frame height, pixels")
    parser.add_argument("--device", default="cpu", help="hf.device (cpu, cuda, auto ...)")
    parser.add_argument(
        "--work-dir",
        type=Path,
        default=None,
        help="where the random-weight models are saved (reused across runs); default: a temp dir",
    )
    args = parser.parse_args(argv)
    if args.iterations < 1 or args.threads < 1 or args.width < 32 or args.height < 32:
        parser.error("--iterations and --threads must be >= 1, --width/--height >= 32")

    import torch
    from rich.console import Console
    from rich.progress import Progress
    from rich.table import Table

    from grounding_service.backends.hf import HFBackend
    from grounding_service.backends.hf_config import HFBackendConfig

    torch.set_num_threads(args.threads)
    console = Console(width=120)  # a readable table also when piped to a file
    with tempfile.TemporaryDirectory(prefix="bench-hf-") as scratch:
        root = args.work_dir or Path(scratch)
        with console.status("building random-weight GroundingDINO-tiny and CLIP ViT-B/32 from their configs"):
            dino_dir, clip_dir = build_models(root)
            backend = HFBackend(
                HFBackendConfig(detector=str(dino_dir), clip=str(clip_dir), device=args.device)
            )
            backend.warmup()
        frame = _frame(args.width, args.height, seed=0)
        boxes = _boxes(args.width, args.height, VERIFY_BOXES, seed=1)
        positive, negative = list(POSITIVE), list(NEGATIVE)
        tokenizer = backend._loaded().detector_processor.tokenizer
        caption = " ".join(f"{p}." for p in positive + negative)
        tokens = len(tokenizer(caption)["input_ids"])
        chunks = len(backend.caption_chunks(positive, negative))

        def two_passes() -> None:
            backend.detect(frame, positive, [])
            backend.detect(frame, [], negative)

        rows: dict[str, list[float]] = {}
        with Progress(console=console, transient=True) as progress:
            backend.detect(frame, positive, negative)  # warm-up at this frame size
            two_passes()
            backend.verify(frame, boxes, positive)
            rows["fused"] = _median_ms(
                lambda: backend.detect(frame, positive, negative), args.iterations, "fused pass", progress
            )
            rows["two"] = _median_ms(two_passes, args.iterations, "two passes", progress)
            rows["verify"] = _median_ms(
                lambda: backend.verify(frame, boxes, positive), args.iterations, "verify", progress
            )

            def cold_text() -> None:
                backend.text_cache.clear()
                backend.verify(frame, boxes, positive)

            rows["verify_cold"] = _median_ms(cold_text, args.iterations, "verify (cold text)", progress)

            def embed() -> None:
                backend.text_cache.clear()
                backend.embed_text(positive + negative)

            rows["embed"] = _median_ms(embed, args.iterations, "embed_text", progress)

    med = {key: statistics.median(values) for key, values in rows.items()}
    table = Table(
        title=f"hf backend, random-weight GroundingDINO-T + CLIP ViT-B/32, {args.width}x{args.height} frame, "
        f"device {backend.device}, {args.threads} thread(s), median of {args.iterations}"
    )
    table.add_column("stage")
    table.add_column("median ms", justify="right")
    table.add_column("min ms", justify="right")
    table.add_column("note")
    notes = {
        "fused": (
            "detect: fused P+ and P- (one pass)",
            f"{len(positive)}+{len(negative)} phrases, {tokens} tokens, {chunks} chunk(s)",
        ),
        "two": ("detect: two passes (P+, then P-)", "the paper's code"),
        "verify": (
            "verify: CLIP crops, text cached",
            f"{VERIFY_BOXES} crops x {len(positive)} prompts, one batch",
        ),
        "verify_cold": ("verify: CLIP crops, text uncached", "first frame of a description"),
        "embed": ("embed_text (uncached)", f"{len(positive) + len(negative)} texts"),
    }
    for key, (label, note) in notes.items():
        table.add_row(label, f"{med[key]:.1f}", f"{min(rows[key]):.1f}", note)
    table.add_row("two passes / fused", f"{med['two'] / med['fused']:.2f}x", "", "speed-up of the fused pass")
    table.add_row(
        "full refresh (fused detect + verify)",
        f"{med['fused'] + med['verify']:.1f}",
        "",
        "the backend's share of one refresh",
    )
    console.print(table)


if __name__ == "__main__":
    main()
