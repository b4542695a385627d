"""``bag_reindex BAG``: make a bag whose recorder was killed readable again (no ROS import).

What ``ros2 bag reindex`` does for rosbag2, for rgiwm's MCAP bags: a recorder killed hard (SIGKILL,
power cut) leaves an MCAP without summary and footer and no ``metadata.yaml``. This command

1. checks the bag: if ``metadata.yaml`` exists and rosbags opens the bag, nothing is done
   (``--force`` rebuilds anyway);
2. otherwise reads every complete record of the MCAP with the ``mcap`` library's stream reader
   (schemas, channels, messages; a chunk cut short by the kill is dropped whole),
3. writes them unchanged (same bytes, log times, schemas and QoS) into a fresh rosbag2 MCAP with
   rosbags' Writer, which also writes ``metadata.yaml``, and puts it in place of the old file
   (``--keep-original`` keeps that as ``<name>.mcap.orig``);
4. notes the recovery in ``run.yaml`` (``recovered`` key), if there is one and it is readable
   (read within rgiwm_common.read_yaml's bounds; otherwise it is left as it is).
"""

from __future__ import annotations

import datetime as _dt
import shutil
import struct
import sys
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Sequence

import yaml
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rgiwm_common import ParameterError, read_yaml
from rgiwm_common.cli import ArgumentParser, existing_dir, one_line, run_cli

__all__ = ['ReindexError', 'ReindexResult', 'bag_is_readable', 'main', 'reindex']


class ReindexError(Exception):
    """The bag cannot be recovered (no MCAP file, no complete record)."""


@dataclass(frozen=True)
class ReindexResult:
    """What reindex did: action ('intact' or 'rebuilt'), messages kept, bytes dropped at the end."""

    bag: Path
    action: str
    messages: int
    dropped_tail_bytes: int
    had_footer: bool


def bag_is_readable(bag: str | Path) -> bool:
    """True when metadata.yaml exists and rosbags opens the bag and its MCAP summary."""
    bag = Path(bag)
    if not (bag / 'metadata.yaml').is_file():
        return False
    try:
        with Reader(bag):
            return True
    except Exception:  # noqa: BLE001 - any reader failure means "needs reindex"
        return False


def _mcap_file(bag: Path) -> Path:
    files = sorted(p for p in bag.glob('*.mcap'))
    if len(files) != 1:
        raise ReindexError(f'{bag}: expected one .mcap file, found {len(files)}')
    return files[0]


def _read_complete_records(path: Path
                           ) -> tuple[list[Schema], list[Channel], list[Message], int, bool]:
    """Schemas, channels and messages of every complete record; bytes after the last one."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    size = path.stat().st_size
    good_end = 0
    had_footer = False
    with path.open('rb') as f:
        reader = StreamReader(f, emit_chunks=True)
        try:
            for record in reader.records:
                if isinstance(record, Chunk):
                    if record.compression == '' and len(record.data) != record.uncompressed_size:
                        break  # cut short by the kill
                    inner = breakup_chunk(record)
                else:
                    inner = [record]
                for r in inner:
                    if isinstance(r, Schema):
                        schemas[r.id] = r
                    elif isinstance(r, Channel):
                        channels[r.id] = r
                    elif isinstance(r, Message):
                        messages.append(r)
                good_end = f.tell()
                if isinstance(record, Footer):
                    had_footer = True
        except (McapError, EOFError, ValueError, OSError, IndexError, struct.error) as err:
            # a record cut short (or garbage) at the end: keep what was complete before it
            del err
    return (list(schemas.values()), list(channels.values()), messages, max(0, size - good_end),
            had_footer)


def reindex(bag: str | Path, force: bool = False, keep_original: bool = False) -> ReindexResult:
    """Rebuild ``bag`` (a rosbag2 MCAP directory) from its readable records; see the module doc.

    Raises ReindexError when there is nothing to recover.
    """
    bag = Path(bag)
    if not bag.is_dir():
        raise ReindexError(f'{bag}: not a bag directory')
    src = _mcap_file(bag)
    if not force and bag_is_readable(bag):
        with Reader(bag) as reader:
            return ReindexResult(bag, 'intact', reader.message_count, 0, True)
    schemas, channels, messages, dropped, had_footer = _read_complete_records(src)
    if not channels:
        raise ReindexError(f'{src}: no complete channel record: nothing can be recovered '
                           '(the recorder was killed before its first flush)')
    schema_by_id = {s.id: s for s in schemas}
    store = get_typestore(Stores.EMPTY)
    for s in schemas:
        if s.encoding != 'ros2msg':
            raise ReindexError(f'{src}: schema {s.name} has encoding {s.encoding!r}, '
                               'only ros2msg is supported')
        store.register(get_types_from_msg(s.data.decode(), s.name))

    work = bag / '.reindex'
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    tmp_bag = work / bag.name  # rosbags names the .mcap after its directory
    writer = Writer(tmp_bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    conns = {}
    for ch in sorted(channels, key=lambda c: c.id):
        schema = schema_by_id.get(ch.schema_id)
        if schema is None:
            raise ReindexError(f'{src}: channel {ch.topic} refers to a missing schema')
        qos = parse_qos(ch.metadata.get('offered_qos_profiles', ''))
        conns[ch.id] = writer.add_connection(
            ch.topic, schema.name, msgdef=schema.data.decode(),
            rihs01=store.hash_rihs01(schema.name), serialization_format=ch.message_encoding,
            offered_qos_profiles=qos)
    kept = 0
    for m in messages:
        conn = conns.get(m.channel_id)
        if conn is not None:
            writer.write(conn, m.log_time, m.data)
            kept += 1
    writer.close()

    if keep_original:
        src.replace(src.with_name(src.name + '.orig'))
    (tmp_bag / f'{bag.name}.mcap').replace(bag / f'{bag.name}.mcap')
    if src.name != f'{bag.name}.mcap' and src.exists():
        src.unlink()  # the new file has the bag's name; the metadata names only that one
    (tmp_bag / 'metadata.yaml').replace(bag / 'metadata.yaml')
    shutil.rmtree(work)
    _note_in_run_yaml(bag, kept, dropped, messages)
    return ReindexResult(bag, 'rebuilt', kept, dropped, had_footer)


def _note_in_run_yaml(bag: Path, kept: int, dropped: int, messages: list[Message]) -> None:
    run = bag / 'run.yaml'
    if not run.is_file():
        return
    try:
        info = read_yaml(run, 'run.yaml') or {}
    except ParameterError:
        return  # a run.yaml that cannot be read (too large, not YAML) is left as it is
    if not isinstance(info, dict):
        return
    last = max((m.log_time for m in messages), default=None)
    info['recovered'] = {
        'by': 'bag_reindex',
        'at': _dt.datetime.now().astimezone().isoformat(timespec='seconds'),
        'messages_kept': kept,
        'dropped_tail_bytes': dropped,
        'last_log_time': None if last is None else _dt.datetime.fromtimestamp(
            last / 1e9, _dt.UTC).astimezone().isoformat(timespec='milliseconds'),
    }
    run.write_text(yaml.safe_dump(info, sort_keys=False), encoding='utf-8')


def _main(argv: Sequence[str] | None = None) -> int:
    ap = ArgumentParser(prog='bag_reindex', description=__doc__.split('\n\n')[0])
    ap.add_argument('bags', nargs='+', type=existing_dir, help='bag directories')
    ap.add_argument('--force', action='store_true', help='rebuild even if the bag opens')
    ap.add_argument('--keep-original', action='store_true',
                    help='keep the old file as <name>.mcap.orig')
    args = ap.parse_args(argv)
    rc = 0
    for bag in args.bags:
        try:
            res = reindex(bag, force=args.force, keep_original=args.keep_original)
        except (ReindexError, ParameterError, OSError) as err:
            print(f'bag_reindex: error: {one_line(err)}', file=sys.stderr)
            rc = 2
            continue
        if res.action == 'intact':
            print(f'bag_reindex: {bag}: intact ({res.messages} messages), nothing to do')
        else:
            print(f'bag_reindex: {bag}: rebuilt with {res.messages} messages '
                  f'({res.dropped_tail_bytes} bytes of an incomplete tail dropped)')
    return rc


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``bag_reindex BAG [BAG...] [--force] [--keep-original]``.

    Exit 0; 2 when an argument is bad or a bag cannot be recovered (one line per bag on
    stderr, the other bags are still done)."""
    return run_cli(_main, argv, 'bag_reindex', expected=(ReindexError,))

if __name__ == '__main__':
    sys.exit(main())
