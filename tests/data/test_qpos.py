"""The optional raw MuJoCo ``qpos`` per step: exact round trip, all-or-none, finite, old files."""

import json

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from test_mcap_io import assert_bit_equal

from hexjax.data import (
    Episode,
    EpisodeWriter,
    InvalidEpisodeError,
    read_episode,
    read_episode_info,
    write_episode,
)
from hexjax.data.schemas import METADATA_NAME

NQ = 36  # conftest.NQ; not imported, since `conftest` is ambiguous across test folders


def _step(ep, t, **extra):
    return dict(
        state=ep.state[t],
        state_mask=ep.state_mask[t],
        part_present=ep.part_present[t],
        action=ep.action[t],
        action_mask=ep.action_mask[t],
        image=ep.image[t],
        stage=int(ep.stage[t]),
        success=bool(ep.success[t]),
        **extra,
    )


def _writer(path, ep):
    labels = {n: getattr(ep, n) for n in ("embodiment", "task", "instruction", "fps", "meta")}
    return EpisodeWriter(path, **labels)


def test_qpos_round_trip_is_bit_exact(tmp_path, make_episode):
    ep = make_episode(9, qpos=True, depth=True)
    ep.qpos[0, :5] = np.array([-0.0, 1e-45, 3.4028235e38, -1.1754944e-38, 0.1], np.float32)
    path = write_episode(tmp_path / "ep.mcap", ep)
    back = read_episode(path)
    assert back.qpos.dtype == np.float32 and back.qpos.shape == (9, NQ)
    assert_bit_equal(ep, back)
    assert np.signbit(back.qpos[0, 0])
    info = read_episode_info(path)
    assert info.has_qpos and info.has_depth


def test_step_writer_records_qpos_on_its_own_foxglove_topic(tmp_path, make_episode):
    ep = make_episode(4, qpos=True)
    with _writer(tmp_path / "s.mcap", ep) as writer:
        for t in range(len(ep)):
            writer.add_step(**_step(ep, t, qpos=ep.qpos[t].astype(np.float64)))  # cast to f32
    assert_bit_equal(ep, read_episode(tmp_path / "s.mcap"))
    with open(tmp_path / "s.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        (channel,) = [c for c in summary.channels.values() if c.topic == "/qpos"]
        schema = summary.schemas[channel.schema_id]
        assert (channel.message_encoding, schema.encoding) == ("json", "jsonschema")
        assert schema.name == "hexjax.Qpos" and json.loads(schema.data)["type"] == "object"
        messages = [m for _, c, m in reader.iter_messages() if c.topic == "/qpos"]
    assert [m.sequence for m in messages] == [0, 1, 2, 3]
    second = json.loads(messages[1].data)
    assert second["step"] == 1 and second["timestamp"] == {"sec": 0, "nsec": 20_000_000}
    assert np.array(second["qpos"], np.float32).tobytes() == ep.qpos[1].tobytes()


def test_without_qpos_the_field_is_none(tmp_path, make_episode):
    path = write_episode(tmp_path / "ep.mcap", make_episode(3))
    assert read_episode(path).qpos is None
    assert not read_episode_info(path).has_qpos
    with open(path, "rb") as f:
        assert "/qpos" not in {c.topic for c in make_reader(f).get_summary().channels.values()}


@pytest.mark.parametrize("first", [True, False])
def test_qpos_on_some_steps_only_raises(tmp_path, make_episode, first):
    ep = make_episode(3, qpos=True)
    with (
        pytest.raises(InvalidEpisodeError, match="step 1: qpos given on some steps only"),
        _writer(tmp_path / "ep.mcap", ep) as writer,
    ):
        writer.add_step(**_step(ep, 0, qpos=ep.qpos[0] if first else None))
        writer.add_step(**_step(ep, 1, qpos=None if first else ep.qpos[1]))
    assert not (tmp_path / "ep.mcap").exists()


def test_qpos_width_must_stay_the_same(tmp_path, make_episode):
    ep = make_episode(2, qpos=True)
    with (
        pytest.raises(InvalidEpisodeError, match=f"step 1: qpos has {NQ - 1} values.*{NQ}"),
        _writer(tmp_path / "ep.mcap", ep) as writer,
    ):
        writer.add_step(**_step(ep, 0, qpos=ep.qpos[0]))
        writer.add_step(**_step(ep, 1, qpos=ep.qpos[1, :-1]))


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_qpos_raises_naming_the_step(tmp_path, make_episode, bad):
    ep = make_episode(4, qpos=True)
    ep.qpos[2, 3] = bad
    with pytest.raises(InvalidEpisodeError, match="step 2: `qpos` holds NaN or infinity"):
        write_episode(tmp_path / "nan.mcap", ep)
    assert list(tmp_path.iterdir()) == []


def test_episode_validates_qpos(make_episode):
    ep = make_episode(3, qpos=True)
    fields = {n: getattr(ep, n) for n in Episode.__dataclass_fields__}
    cast = Episode(**{**fields, "qpos": ep.qpos.astype(np.float64)})
    assert cast.qpos.dtype == np.float32 and cast.qpos.tobytes() == ep.qpos.tobytes()
    assert cast.nbytes == make_episode(3).nbytes + ep.qpos.nbytes
    for shape in [(2, NQ), (3,), (3, 0), (3, NQ, 1)]:
        with pytest.raises(InvalidEpisodeError, match="`qpos` has shape"):
            Episode(**{**fields, "qpos": np.zeros(shape, np.float32)})
    with pytest.raises(InvalidEpisodeError, match="`qpos` must be floating point"):
        Episode(**{**fields, "qpos": np.zeros((3, NQ), np.int32)})


def test_file_from_before_qpos_still_reads(tmp_path, make_episode):
    """A file whose metadata has no ``has_qpos`` key (written before the field existed)."""
    ep = make_episode(5)
    new = write_episode(tmp_path / "new.mcap", ep)
    old = tmp_path / "old.mcap"
    with open(new, "rb") as src, open(old, "wb") as dst:  # same records, metadata key dropped
        reader = make_reader(src)
        writer = Writer(dst)
        writer.start(profile="", library="hexjax.data")
        schema_ids, channel_ids = {}, {}
        for schema, channel, message in reader.iter_messages():
            if schema.id not in schema_ids:
                schema_ids[schema.id] = writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            if channel.id not in channel_ids:
                channel_ids[channel.id] = writer.register_channel(
                    channel.topic, channel.message_encoding, schema_ids[schema.id]
                )
            writer.add_message(
                channel_ids[channel.id],
                log_time=message.log_time,
                data=message.data,
                publish_time=message.publish_time,
                sequence=message.sequence,
            )
        (record,) = [m for m in reader.iter_metadata() if m.name == METADATA_NAME]
        assert "has_qpos" in record.metadata
        older = {k: v for k, v in record.metadata.items() if k != "has_qpos"}
        writer.add_metadata(METADATA_NAME, older)
        writer.finish()
    assert not read_episode_info(old).has_qpos
    back = read_episode(old)
    assert back.qpos is None
    assert_bit_equal(ep, back)
