"""The sentence encoder (grounding_service.text_encoder): all-MiniLM-L6-v2 from its offline wheel."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from grounding_service import text_encoder

TEXTS = ["yellow patrol boat", "a small green buoy", "the magenta sphere, not the cylinder", "tug", ""]


def test_vectors_are_normalised_and_cached() -> None:
    vectors = text_encoder.encode(TEXTS)
    assert vectors.shape == (len(TEXTS), text_encoder.DIM) and vectors.dtype == np.float32
    assert np.allclose(np.linalg.norm(vectors, axis=1), 1.0, atol=1e-5)
    again = text_encoder.encode(TEXTS[:2])
    assert np.array_equal(again, vectors[:2])
    assert text_encoder.encode([]).shape == (0, text_encoder.DIM)


def test_meaning_is_closer_than_unrelated_text() -> None:
    boat, cutter, banana = text_encoder.encode(["patrol boat", "coast guard cutter", "banana bread recipe"])
    assert boat @ cutter > boat @ banana + 0.2


def test_same_vectors_as_sentence_transformers() -> None:
    """The written-out forward pass equals sentence-transformers on the same weights."""
    st = pytest.importorskip("sentence_transformers")
    model = st.SentenceTransformer(str(text_encoder.model_dir()), device="cpu")
    want = model.encode(TEXTS[:4], normalize_embeddings=True, convert_to_numpy=True)
    got = text_encoder.encode(TEXTS[:4])
    assert np.abs(got - want).max() < 1e-5


def test_thread_safe() -> None:
    results: list[np.ndarray] = []
    errors: list[BaseException] = []

    def work(i: int) -> None:
        try:
            results.append(text_encoder.encode([f"buoy number {i}", "tanker"]))
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=work, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(results) == 6
    assert all(np.allclose(r[1], results[0][1], atol=1e-6) for r in results)


def test_word_pieces_are_a_general_lexicon() -> None:
    words = text_encoder.word_pieces()
    assert len(words) > 15000
    assert {"boat", "ship", "yellow", "please", "harbour"} <= words
