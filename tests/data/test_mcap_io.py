"""MCAP episodes: bit-exact round trip, Foxglove-readable schemas, safe writing."""

import base64
import json

import numpy as np
import pytest
from mcap.reader import make_reader

from hexjax.data import (
    EpisodeWriter,
    InvalidEpisodeError,
    read_episode,
    read_episode_info,
    write_episode,
)
from hexjax.errors import DataError

ARRAYS = (
    "state",
    "state_mask",
    "part_present",
    "action",
    "action_mask",
    "image",
    "stage",
    "success",
    "depth",
    "qpos",
)


def assert_bit_equal(a, b):
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        if x is None or y is None:
            assert x is None and y is None, name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs after the round trip"
    for name in ("instruction", "embodiment", "task", "fps", "meta"):
        assert getattr(a, name) == getattr(b, name), name


@pytest.mark.parametrize("depth", [False, True])
def test_round_trip_is_bit_exact(tmp_path, make_episode, depth):
    ep = make_episode(23, depth=depth, image_hw=(12, 20))
    # Values whose text form is easy to get wrong: -0.0, a subnormal, the float32 extremes.
    special = np.array([-0.0, 1e-45, 3.4028235e38, -1.1754944e-38, 0.1], np.float32)
    ep.state[0, 0, :5] = special
    ep.action[1, 0, :5] = special
    if depth:  # raw float32 bytes: even non-finite sensor values survive
        ep.depth[0, 0, :3] = [np.inf, -np.inf, np.nan]
    back = read_episode(write_episode(tmp_path / "ep.mcap", ep))
    assert_bit_equal(ep, back)
    assert np.signbit(back.state[0, 0, 0])


def test_step_writer_matches_whole_episode_writer(tmp_path, make_episode):
    ep = make_episode(7, embodiment="beta", task="carry")
    with EpisodeWriter(
        tmp_path / "steps.mcap",
        embodiment="beta",
        task="carry",
        instruction=ep.instruction,
        meta=ep.meta,
    ) as writer:
        for t in range(len(ep)):
            writer.add_step(
                state=ep.state[t],
                state_mask=ep.state_mask[t],
                part_present=ep.part_present[t],
                action=ep.action[t],
                action_mask=ep.action_mask[t],
                image=ep.image[t],
                stage=int(ep.stage[t]),
                success=bool(ep.success[t]),
            )
    assert_bit_equal(ep, read_episode(tmp_path / "steps.mcap"))
    info = read_episode_info(tmp_path / "steps.mcap")
    assert (info.length, info.embodiment, info.task, info.image_size) == (
        7,
        "beta",
        "carry",
        (16, 16),
    )


def test_channels_use_foxglove_readable_schemas(tmp_path, make_episode):
    path = write_episode(tmp_path / "ep.mcap", make_episode(3, depth=True))
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {"/state", "/action", "/labels", "/camera/image", "/camera/depth"}
        for channel in by_topic.values():
            schema = summary.schemas[channel.schema_id]
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            assert json.loads(schema.data)["type"] == "object"
        assert (
            summary.schemas[by_topic["/camera/image"].schema_id].name == "foxglove.CompressedImage"
        )
        assert summary.schemas[by_topic["/camera/depth"].schema_id].name == "foxglove.RawImage"
        messages = {}
        for _, channel, message in reader.iter_messages():
            messages.setdefault(channel.topic, []).append(message)
    image = json.loads(messages["/camera/image"][1].data)
    assert image["format"] == "png" and image["frame_id"] == "head_camera"
    assert base64.b64decode(image["data"]).startswith(b"\x89PNG")
    assert image["timestamp"] == {"sec": 0, "nsec": 20_000_000}  # step 1 at 50 Hz
    state = json.loads(messages["/state"][2].data)
    assert state["step"] == 2 and len(state["parts"]["left_arm"]["values"]) == 32
    assert [m.sequence for m in messages["/labels"]] == [0, 1, 2]


def test_jpeg_is_close_but_png_is_the_exact_default(tmp_path, make_episode):
    ep = make_episode(2, image_hw=(32, 32))
    ep.image[:] = np.linspace(0, 255, 32, dtype=np.uint8)[None, None, :, None]  # smooth ramp
    back = read_episode(write_episode(tmp_path / "j.mcap", ep, image_format="jpeg"))
    assert np.abs(back.image.astype(int) - ep.image).mean() < 4


def test_refuses_to_overwrite_unless_asked(tmp_path, make_episode):
    path = write_episode(tmp_path / "ep.mcap", make_episode(3))
    with pytest.raises(DataError, match="overwrite=True"):
        write_episode(path, make_episode(4))
    assert read_episode_info(path).length == 3
    write_episode(path, make_episode(4), overwrite=True)
    assert read_episode_info(path).length == 4


def test_failed_recording_leaves_no_file(tmp_path, make_episode):
    ep = make_episode(3)
    with (
        pytest.raises(RuntimeError),
        EpisodeWriter(
            tmp_path / "ep.mcap", embodiment="alpha", task="pour", instruction=ep.instruction
        ) as writer,
    ):
        writer.add_episode_steps(ep)
        assert len(writer) == 3
        raise RuntimeError("expert crashed")
    assert list(tmp_path.iterdir()) == []


def test_rejects_bad_steps(tmp_path, make_episode):
    ep = make_episode(3)
    ep.state[1, 0, 0] = np.nan
    with pytest.raises(InvalidEpisodeError, match="step 1: `state` holds NaN"):
        write_episode(tmp_path / "nan.mcap", ep)
    assert not (tmp_path / "nan.mcap").exists()
    with (
        pytest.raises(InvalidEpisodeError, match="shape"),
        EpisodeWriter(
            tmp_path / "s.mcap", embodiment="alpha", task="pour", instruction="x"
        ) as writer,
    ):
        writer.add_step(
            state=ep.state[0, :5],
            state_mask=ep.state_mask[0, :5],
            part_present=ep.part_present[0, :5],
            action=ep.action[0],
            action_mask=ep.action_mask[0],
            image=ep.image[0],
        )
    with pytest.raises(InvalidEpisodeError, match="dtype bool"):
        type(ep)(**{**_fields(ep), "state_mask": ep.state_mask.astype(np.int8)})


def _fields(ep):
    names = ARRAYS + ("instruction", "embodiment", "task", "fps", "meta")
    return {n: getattr(ep, n) for n in names}
