"""``sgnav eval --record-gallery``: each gallery episode also written as an MCAP recording, read back
with a third-party decoder (mcap + mcap-ros2-support)."""

from __future__ import annotations

import json
from collections import Counter

import pytest

from services.recording import topic
from sgnav.evaluation.config import EvalConfig
from sgnav.evaluation.runner import run

#: Short episodes: the recording needs a handful of steps, not a full approach.
STEPS = 40


def _read(path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    counts: Counter[str] = Counter()
    commands, images, events = [], [], []
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] += 1
            if channel.topic == topic("asv0", "cmd_vel"):
                commands.append(decoded)
            elif channel.topic == topic("asv0", "camera"):
                images.append(decoded)
            elif channel.topic == topic("asv0", "episode"):
                events.append(json.loads(decoded.data))
    return counts, commands, images, events


@pytest.mark.slow
def test_gallery_episodes_are_recorded(tmp_path) -> None:
    config = EvalConfig(
        experiments=["exp1"],
        episodes=1,
        seeds=(0,),
        out=tmp_path,
        max_episode_steps=STEPS,
        plots=True,  # the gallery is drawn with the figures
        gallery=True,
        record_gallery=True,
        progress=False,
    )
    assert run(config).complete
    gallery = json.loads((tmp_path / "gallery" / "gallery.json").read_text())
    assert gallery, "the gallery chose no episode"
    for item in gallery:
        # Recording only observes: the replay still equals the stored episode.
        assert item["replay_matches"], item
        mcap = (tmp_path / "gallery" / item["file"]).with_suffix(".mcap")
        assert mcap.is_file(), f"no recording beside {item['file']}"
        counts, commands, images, events = _read(mcap)
        assert len(commands) == len(images) > 0
        assert len(commands) <= STEPS
        assert counts[topic("asv0", "odom")] >= len(commands)
        assert [e["event"] for e in events] == ["reset", "done"]
        assert events[-1]["outcome"] == item["outcome"]
        assert all(abs(c.linear.x) <= 2.5 + 1e-6 for c in commands)


def test_record_gallery_is_off_by_default() -> None:
    assert EvalConfig(experiments=["exp1"]).record_gallery is False
