"""``contiro bag reindex`` (bag_recover): what a killed recorder's MCAP file gives back.

No ROS here: bags are written with the recorder's writer and flushed the way the recorder
flushes (close the open chunk, hand it to the OS); a kill is a copy of the file as it was at
some byte. The guarantee: every message of a chunk that ends before the cut comes back, in
order, nothing else, and the result reads with rosbags and with the ``mcap`` package.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from rosbags.interfaces import QosDurability, QosReliability
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from contiro_bringup.bag_recover import (
    ScanResult,
    is_terminated,
    needs_reindex,
    reindex_bag,
    scan_mcap,
)

MESSAGES = 60
FLUSH_EVERY = 7  # messages between flushes


def _qos():  # type: ignore[no-untyped-def]
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from contiro_bringup.bag import to_bag_qos

    return to_bag_qos(
        QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
    )


def _write_bag(bag: Path) -> tuple[list[tuple[int, int]], list[tuple[str, int, bytes]]]:
    """A closed two-topic bag, flushed every FLUSH_EVERY messages.

    Returns (file size, messages on disk) after each flush, and the messages written.
    """
    from contiro_bringup.bag import _TYPESTORE

    string = _TYPESTORE.types['std_msgs/msg/String']
    number = _TYPESTORE.types['std_msgs/msg/Float64']
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    text = writer.add_connection(
        '/t/text', 'std_msgs/msg/String', typestore=_TYPESTORE, offered_qos_profiles=[_qos()]
    )
    value = writer.add_connection('/t/value', 'std_msgs/msg/Float64', typestore=_TYPESTORE)
    storage = writer.storage
    flushes: list[tuple[int, int]] = []
    written: list[tuple[str, int, bytes]] = []
    for i in range(MESSAGES):
        stamp_ns = 1_000_000_000 + 10_000_000 * i
        if i % 3:
            data = _TYPESTORE.serialize_cdr(string(data=f'message {i}'), 'std_msgs/msg/String')
            writer.write(text, stamp_ns, data)
            written.append(('/t/text', stamp_ns, bytes(data)))
        else:
            data = _TYPESTORE.serialize_cdr(number(data=float(i)), 'std_msgs/msg/Float64')
            writer.write(value, stamp_ns, data)
            written.append(('/t/value', stamp_ns, bytes(data)))
        if (i + 1) % FLUSH_EVERY == 0:
            storage.close_chunk()  # type: ignore[union-attr]
            storage.bio.flush()  # type: ignore[union-attr]
            flushes.append(((bag / f'{bag.name}.mcap').stat().st_size, i + 1))
    writer.close()
    return flushes, written


def _read(bag: Path) -> list[tuple[str, int, bytes]]:
    with Reader(bag) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


def _read_independently(mcap_file: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader  # the reference MCAP library (requirements.txt)

    with mcap_file.open('rb') as stream:
        return [
            (channel.topic, message.log_time, bytes(message.data))
            for _, channel, message in make_reader(stream).iter_messages()
        ]


@pytest.fixture
def flushed_bag(tmp_path: Path) -> tuple[Path, list[tuple[int, int]], list]:
    bag = tmp_path / 'source'
    flushes, written = _write_bag(bag)
    return bag, flushes, written


def _expected_at(cut: int, flushes: list[tuple[int, int]], full_size: int) -> int:
    """Messages a cut at byte ``cut`` must give back at least: those flushed before it."""
    if cut >= full_size:
        return MESSAGES
    taken = 0
    for size, count in flushes:
        if size <= cut:
            taken = count
    return taken


def _at_most(cut: int, flushes: list[tuple[int, int]]) -> int:
    """Messages a cut may give back at most: none of a chunk that was not yet written."""
    for size, count in flushes:
        if size > cut:
            return count
    return MESSAGES


def test_a_cut_at_any_byte_gives_back_every_complete_chunk(flushed_bag) -> None:
    bag, flushes, written = flushed_bag
    source = (bag / f'{bag.name}.mcap').read_bytes()
    # every byte around each flush point, and a stride through the rest
    cuts = set(range(0, len(source) + 1, 13))
    for size, _ in flushes:
        cuts.update(range(max(0, size - 20), min(len(source), size + 20) + 1))
    previous = 0
    for cut in sorted(cuts):
        path = bag.parent / 'cut.mcap'
        path.write_bytes(source[:cut])
        scan = ScanResult(path, 0)
        topics = {}
        got = []
        for item in scan_mcap(path, scan):
            if hasattr(item, 'topic'):
                topics[item.id] = item.topic
            elif hasattr(item, 'log_time_ns'):
                got.append((topics[item.channel_id], item.log_time_ns, item.data))
        assert got == written[: len(got)], cut  # a prefix, unchanged
        lowest = _expected_at(cut, flushes, len(source))
        assert lowest <= len(got) <= _at_most(cut, flushes), (cut, scan.stop_reason)
        if any(cut == size for size, _ in flushes):
            assert len(got) == lowest, cut
        assert len(got) >= previous, cut
        previous = len(got)
        assert scan.terminated == (cut == len(source))
        assert scan.good_bytes <= cut
    assert previous == MESSAGES
    print(f'\n{len(cuts)} cuts of a {len(source)} byte file, {len(flushes)} flushes')


@pytest.mark.parametrize('where', ['start', 'header', 'chunk 1', 'chunk 4', 'chunk 7', 'summary'])
def test_reindex_rewrites_a_cut_bag_that_both_readers_open(
    flushed_bag, tmp_path: Path, where: str
) -> None:
    source_bag, flushes, written = flushed_bag
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    if where.startswith('chunk'):  # the middle of the chunk after that flush
        k = int(where.split()[1])
        cut = (flushes[k - 1][0] + flushes[k][0]) // 2
    else:
        cut = {'start': 0, 'header': 20, 'summary': len(source) - 30}[where]
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed.mcap').write_bytes(source[:cut])
    assert needs_reindex(bag)
    assert not is_terminated(bag / 'killed.mcap')

    result = reindex_bag(bag)
    # a cut in the summary section: the data section, every message, is whole
    expected = written if where == 'summary' else written[: _expected_at(cut, flushes, len(source))]
    assert result.rewritten
    assert result.message_count == len(expected)
    assert (bag / 'killed.mcap.unterminated').read_bytes() == source[:cut]
    assert not needs_reindex(bag)
    assert is_terminated(bag / 'killed.mcap')
    assert _read(bag) == expected
    independent = _read_independently(bag / 'killed.mcap')
    assert independent == expected
    if expected:
        with Reader(bag) as reader:
            by_topic = {c.topic: c for c in reader.connections}
        # types, definitions and the offered QoS (latched stays latched) survive
        text = by_topic['/t/text']
        assert text.msgtype == 'std_msgs/msg/String'
        (offer,) = text.ext.offered_qos_profiles
        assert offer.durability == QosDurability.TRANSIENT_LOCAL
        assert offer.reliability == QosReliability.RELIABLE
        assert offer.depth == 1


def test_a_reindexed_bag_names_jazzy_and_its_channels_type_hashes(
    flushed_bag, tmp_path: Path
) -> None:
    import yaml
    from mcap.reader import make_reader

    from contiro_bringup.bag import _TYPESTORE

    source_bag, flushes, _ = flushed_bag
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed.mcap').write_bytes(source[: flushes[3][0] + 10])
    assert reindex_bag(bag).rewritten
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['ros_distro'] == 'jazzy'
    with (bag / 'killed.mcap').open('rb') as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None
    hashes = {c.topic: c.metadata['topic_type_hash'] for c in summary.channels.values()}
    assert hashes == {
        '/t/text': _TYPESTORE.hash_rihs01('std_msgs/msg/String'),
        '/t/value': _TYPESTORE.hash_rihs01('std_msgs/msg/Float64'),
    }


def test_a_complete_bag_is_left_alone_unless_forced(flushed_bag) -> None:
    bag, _, written = flushed_bag
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert not needs_reindex(bag)
    result = reindex_bag(bag)
    assert not result.rewritten
    assert result.message_count == MESSAGES
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before

    forced = reindex_bag(bag, force=True)
    assert forced.rewritten and forced.scans[0].terminated
    assert _read(bag) == written
    assert (bag / 'metadata.yaml.before-reindex').read_bytes() == before['metadata.yaml']


def test_bytes_after_the_last_complete_chunk_are_ignored(flushed_bag, tmp_path: Path) -> None:
    source_bag, flushes, written = flushed_bag
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    size, count = flushes[3]
    bag = tmp_path / 'garbage'
    bag.mkdir()
    # a torn write: a chunk opcode announcing more than there is, then noise
    junk = bytes([0x06]) + (50).to_bytes(8, 'little') + bytes(range(30))
    (bag / 'garbage.mcap').write_bytes(source[:size] + junk)
    result = reindex_bag(bag)
    assert result.message_count == count
    assert 'cut' in result.scans[0].stop_reason
    assert _read(bag) == written[:count]


def test_a_corrupt_chunk_stops_the_salvage_there(flushed_bag, tmp_path: Path) -> None:
    source_bag, flushes, written = flushed_bag
    source = bytearray((source_bag / f'{source_bag.name}.mcap').read_bytes())
    size, count = flushes[2]
    # the next chunk's uncompressed size field (after opcode, length, start, end)
    assert source[size] == 0x06
    source[size + 9 + 16 : size + 9 + 24] = (10**6).to_bytes(8, 'little')
    bag = tmp_path / 'corrupt'
    bag.mkdir()
    (bag / 'corrupt.mcap').write_bytes(bytes(source))
    result = reindex_bag(bag)
    assert result.message_count == count
    assert 'corrupt' in result.scans[0].stop_reason
    assert _read(bag) == written[:count]


def test_not_an_mcap_bag_is_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match='not a bag directory'):
        reindex_bag(tmp_path / 'missing')
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(FileNotFoundError, match='no .mcap file'):
        reindex_bag(empty)
    sqlite = tmp_path / 'sqlite'
    sqlite.mkdir()
    (sqlite / 'sqlite.db3').write_bytes(b'')
    with pytest.raises(ValueError, match='sqlite3'):
        reindex_bag(sqlite)
    noise = tmp_path / 'noise'
    noise.mkdir()
    (noise / 'noise.mcap').write_bytes(b'not an mcap file at all')
    result = reindex_bag(noise)
    assert result.message_count == 0
    assert result.scans[0].stop_reason == 'no MCAP magic at the start'


def test_an_interrupted_reindex_leaves_the_bag_as_it_was(
    flushed_bag, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    source_bag, flushes, _ = flushed_bag
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed.mcap').write_bytes(source[: flushes[4][0] + 5])

    def fail(*_: object) -> None:
        raise OSError('disk full')

    monkeypatch.setattr(Writer, 'close', fail)
    with pytest.raises(OSError, match='disk full'):
        reindex_bag(bag)
    assert sorted(p.name for p in bag.iterdir()) == ['killed.mcap']
    assert not (tmp_path / '.killed.reindex').exists()
    monkeypatch.undo()
    assert reindex_bag(bag).message_count == flushes[4][1]


def test_a_reindex_interrupted_after_setting_the_old_file_aside_starts_again(
    flushed_bag, tmp_path: Path
) -> None:
    source_bag, flushes, written = flushed_bag
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    bag = tmp_path / 'killed'
    bag.mkdir()
    (bag / 'killed.mcap.unterminated').write_bytes(source[: flushes[3][0] + 9])
    assert needs_reindex(bag)
    result = reindex_bag(bag)
    assert result.message_count == flushes[3][1]
    assert sorted(p.name for p in bag.iterdir()) == [
        'killed.mcap',
        'killed.mcap.unterminated',
        'metadata.yaml',
    ]
    assert _read(bag) == written[: flushes[3][1]]


def test_the_command_line_default_flush_interval_is_the_recorders() -> None:
    import argparse

    from contiro_bringup import cli
    from contiro_bringup.bag import DEFAULT_FLUSH_INTERVAL_S

    assert cli.DEFAULT_FLUSH_INTERVAL_S == DEFAULT_FLUSH_INTERVAL_S
    args = cli.build_parser().parse_args(['bag', 'record', 'out'])
    assert args.flush_interval == DEFAULT_FLUSH_INTERVAL_S
    for bad in ('-1', 'nan', 'inf'):
        with pytest.raises(argparse.ArgumentTypeError):
            cli._non_negative(bad)


def test_the_reindex_command_reports_what_it_recovered(
    flushed_bag, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from contiro_bringup import cli

    source_bag, flushes, _ = flushed_bag
    bag = tmp_path / 'killed'
    shutil.copytree(source_bag, bag)
    (bag / 'metadata.yaml').unlink()
    mcap = bag / f'{source_bag.name}.mcap'
    mcap.write_bytes(mcap.read_bytes()[: flushes[5][0] + 3])
    args = cli.build_parser().parse_args(['bag', 'reindex', str(bag)])
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert f'rewrote {bag} with {flushes[5][1]} messages' in out
    assert 'unterminated' in out
    args = cli.build_parser().parse_args(['bag', 'reindex', str(tmp_path / 'nothing')])
    assert args.func(args) == 1


def test_info_on_a_killed_bag_says_to_reindex_and_record_never_overwrites(
    flushed_bag,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from contiro_bringup import cli

    # `bag record` installs SIGINT/SIGTERM handlers: not in the pytest process
    monkeypatch.setattr(cli.signal, 'signal', lambda *_: None)

    source_bag, flushes, _ = flushed_bag
    bag = tmp_path / 'killed'
    bag.mkdir()
    source = (source_bag / f'{source_bag.name}.mcap').read_bytes()
    (bag / 'killed.mcap').write_bytes(source[: flushes[2][0]])
    info = cli.build_parser().parse_args(['bag', 'info', str(bag)])
    assert info.func(info) == 1
    assert f'contiro bag reindex {bag}' in capsys.readouterr().err
    reindex_bag(bag)
    assert info.func(info) == 0
    assert f'messages:  {flushes[2][1]}' in capsys.readouterr().out

    before = sorted(p.name for p in bag.iterdir())
    record = cli.build_parser().parse_args(['bag', 'record', str(bag)])
    assert record.func(record) == 2
    assert 'exists already' in capsys.readouterr().err
    assert sorted(p.name for p in bag.iterdir()) == before
