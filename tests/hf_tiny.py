"""Tiny random GroundingDINO, OWLv2 and CLIP models with their processors, built offline.

Each builder writes a model directory with ``save_pretrained`` so that tests load it back through
the real ``from_pretrained`` path, exactly as downloaded weights would be. The weights are random:
tests check shapes, bookkeeping and error handling, never what the models see.
"""

from __future__ import annotations

import json
import string
from pathlib import Path

#: GroundingDINO's phrase splitter hard-codes these BERT ids; the generated vocab must match them.
BERT_SPECIAL_IDS = {"[PAD]": 0, "[UNK]": 100, "[CLS]": 101, "[SEP]": 102, "[MASK]": 103, ".": 1012, "?": 1029}
#: Whole words in the test vocab (each one token); any other word splits into letter pieces.
TINY_WORDS = ("boat", "buoy", "yellow", "red", "green", "pier", "wave", "patrol", "ship", "marker")
#: Side of the square images the tiny detectors are built for, in pixels.
TINY_IMAGE_SIDE = 64
#: GroundingDINO input edge, pixels: large enough that its deepest feature map (stride 64) keeps > 1 cell.
TINY_DINO_EDGE = 128


def _bert_vocab() -> list[str]:
    """A BERT word-piece vocab with the special tokens at their canonical ids."""
    pieces = [*TINY_WORDS, *string.ascii_lowercase, *(f"##{c}" for c in string.ascii_lowercase)]
    pieces += [*string.digits, ",", "-", "'", "!"]
    size = max(BERT_SPECIAL_IDS.values()) + 1 + len(pieces)
    vocab: list[str | None] = [None] * size
    for token, index in BERT_SPECIAL_IDS.items():
        vocab[index] = token
    free = iter(i for i in range(size) if vocab[i] is None)
    for piece in pieces:
        vocab[next(free)] = piece
    return [token if token is not None else f"[unused{i}]" for i, token in enumerate(vocab)]


def build_tiny_grounding_dino(directory: Path) -> Path:
    """Save a tiny random GroundingDINO model, tokenizer and image processor to ``directory``."""
    import torch
    from transformers import (
        BertConfig,
        BertTokenizer,
        GroundingDinoConfig,
        GroundingDinoForObjectDetection,
        GroundingDinoProcessor,
        SwinConfig,
    )
    from transformers.models.grounding_dino.image_processing_pil_grounding_dino import (
        GroundingDinoImageProcessorPil,
    )

    torch.manual_seed(0)
    directory.mkdir(parents=True, exist_ok=True)
    vocab = _bert_vocab()
    (directory / "vocab.txt").write_text("\n".join(vocab) + "\n", encoding="utf-8")
    tokenizer = BertTokenizer(vocab=str(directory / "vocab.txt"))
    backbone = SwinConfig(
        embed_dim=16,
        depths=[1, 1, 1, 1],
        num_heads=[1, 1, 1, 1],
        window_size=4,
        image_size=TINY_IMAGE_SIDE,
        out_features=["stage2", "stage3", "stage4"],
        out_indices=[2, 3, 4],
    )
    text = BertConfig(
        vocab_size=len(vocab),
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=37,
        max_position_embeddings=512,
    )
    config = GroundingDinoConfig(
        backbone_config=backbone,
        text_config=text,
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_ffn_dim=32,
        decoder_ffn_dim=32,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        num_queries=30,
        num_feature_levels=4,
        encoder_n_points=2,
        decoder_n_points=2,
    )
    model = GroundingDinoForObjectDetection(config).eval()
    image_processor = GroundingDinoImageProcessorPil(
        size={"shortest_edge": TINY_DINO_EDGE, "longest_edge": TINY_DINO_EDGE}
    )
    GroundingDinoProcessor(image_processor=image_processor, tokenizer=tokenizer).save_pretrained(directory)
    model.save_pretrained(directory)
    return directory


def _clip_tokenizer(directory: Path):
    """A byte-level BPE CLIP tokenizer over letters and the tiny test words."""
    from transformers import CLIPTokenizer

    letters = list(string.ascii_lowercase) + [f"{c}</w>" for c in string.ascii_lowercase]
    words = [f"{word}</w>" for word in TINY_WORDS]
    # "!" first, as in CLIP's vocab: OWLv2 drops queries whose first token id is 0 as padding.
    punctuation = ["!", ".", ".</w>", ",</w>", "-</w>", "'</w>"]
    tokens = punctuation + letters + words
    vocab = {token: index for index, token in enumerate(tokens)}
    # Merges that build each test word from its letters, left to right.
    merges: list[str] = []
    seen: set[str] = set()
    for word in TINY_WORDS:
        current = word[0]
        for position, char in enumerate(word[1:], start=1):
            last = position == len(word) - 1
            piece = f"{char}</w>" if last else char
            merged = current + piece
            if f"{current} {piece}" not in seen:
                seen.add(f"{current} {piece}")
                merges.append(f"{current} {piece}")
                vocab.setdefault(merged, len(vocab))
            current = merged
    for special in ("<|startoftext|>", "<|endoftext|>"):  # at the end, as in CLIP's vocab
        vocab[special] = len(vocab)
    (directory / "vocab.json").write_text(json.dumps(vocab), encoding="utf-8")
    (directory / "merges.txt").write_text("#version: 0.2\n" + "\n".join(merges) + "\n", encoding="utf-8")
    tokenizer = CLIPTokenizer(vocab=str(directory / "vocab.json"), merges=str(directory / "merges.txt"))
    return tokenizer, len(vocab)


def _clip_tower_configs(tokenizer, vocab_size: int, image_size: int, patch_size: int, max_text: int):
    """Text and vision tower settings, 32 wide, with the tokenizer's special ids."""
    text = dict(
        vocab_size=vocab_size,
        hidden_size=32,
        intermediate_size=37,
        num_hidden_layers=1,
        num_attention_heads=2,
        max_position_embeddings=max_text,
        # Pooling takes the EOS position; wrong ids make it silently pick position 0.
        bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
        pad_token_id=tokenizer.pad_token_id,
    )
    vision = dict(
        hidden_size=32,
        intermediate_size=37,
        num_hidden_layers=1,
        num_attention_heads=2,
        image_size=image_size,
        patch_size=patch_size,
    )
    return text, vision


def build_tiny_clip(directory: Path) -> Path:
    """Save a tiny random CLIP model and processor (32-px images, 16-d embeddings) to ``directory``."""
    import torch
    from transformers import CLIPConfig, CLIPModel, CLIPProcessor
    from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil

    torch.manual_seed(0)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer, vocab_size = _clip_tokenizer(directory)
    text, vision = _clip_tower_configs(tokenizer, vocab_size, image_size=32, patch_size=8, max_text=77)
    config = CLIPConfig(text_config=text, vision_config=vision, projection_dim=16)
    model = CLIPModel(config).eval()
    image_processor = CLIPImageProcessorPil(size={"shortest_edge": 32}, crop_size={"height": 32, "width": 32})
    CLIPProcessor(image_processor=image_processor, tokenizer=tokenizer).save_pretrained(directory)
    model.save_pretrained(directory)
    return directory


def build_tiny_owlv2(directory: Path) -> Path:
    """Save a tiny random OWLv2 detector and processor (64-px square input) to ``directory``."""
    import torch
    from transformers import Owlv2Config, Owlv2ForObjectDetection, Owlv2Processor
    from transformers.models.owlv2.image_processing_pil_owlv2 import Owlv2ImageProcessorPil

    torch.manual_seed(0)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer, vocab_size = _clip_tokenizer(directory)
    tokenizer.model_max_length = 16  # OWLv2's query length, as in the released tokenizer
    text, vision = _clip_tower_configs(
        tokenizer, vocab_size, image_size=TINY_IMAGE_SIDE, patch_size=16, max_text=16
    )
    # The class head compares image embeddings against text embeddings of the text tower width.
    config = Owlv2Config(text_config=text, vision_config=vision, projection_dim=32)
    model = Owlv2ForObjectDetection(config).eval()
    with torch.no_grad():
        # Shrink the random box head so boxes stay near OWLv2's patch-grid prior instead of
        # collapsing to zero-area extremes (which the backend rightly drops).
        model.box_head.dense2.weight.mul_(0.01)
        model.box_head.dense2.bias.zero_()
    image_processor = Owlv2ImageProcessorPil(size={"height": TINY_IMAGE_SIDE, "width": TINY_IMAGE_SIDE})
    Owlv2Processor(image_processor=image_processor, tokenizer=tokenizer).save_pretrained(directory)
    model.save_pretrained(directory)
    return directory


def tiny_hf_settings(directory: Path) -> dict:
    """``GroundingConfig.hf`` settings for a tiny GroundingDINO and CLIP built under ``directory``, on the
    CPU; the box threshold is low because random weights score every box low."""
    return {
        "detector": str(build_tiny_grounding_dino(directory / "dino")),
        "clip": str(build_tiny_clip(directory / "clip")),
        "device": "cpu",
        "dino_box_threshold": 0.05,
    }
