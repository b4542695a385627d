"""BagWriter and bag_reindex without ROS: topics, type hashes, flushing, recovery of a cut file."""

import datetime as dt
import json
import os
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader

from rgiwm_bags.bagindex import ReindexError, bag_is_readable, reindex
from rgiwm_bags.bagindex import main as reindex_main
from rgiwm_bags.bagwriter import (BagWriter, BagWriterError, TopicSpec, default_output_dir,
                                  default_topics, find_msg_files, make_typestore,
                                  parse_topic_args)


@pytest.fixture(scope='module')
def store():
    return make_typestore()


def _gt_sample(store, k):
    T = store.types['builtin_interfaces/msg/Time']
    H = store.types['std_msgs/msg/Header']
    G = store.types['rgiwm_interfaces/msg/WheelGroundTruth']
    sec, nsec = divmod(k * 1_000_000, 1_000_000_000)
    fields = dict(motor_angle_rad=float(k), load_angle_rad=0.0, motor_velocity_radps=0.0,
                  load_velocity_radps=0.0, torsion_angle_rad=-0.0183, torsional_velocity_radps=0.0,
                  joint_torque_nm=0.5 * k, motor_torque_nm=1.0, slip_ratio=0.0,
                  friction_coefficient=0.0, driving_force_n=0.0, backlash_width_rad=0.0366,
                  contact=0)
    return G(H(T(sec, nsec), 'x'), **fields)


def _gt(store, k):
    G = store.types['rgiwm_interfaces/msg/WheelGroundTruth']
    return store.serialize_cdr(_gt_sample(store, k), G.__msgtype__)


def _gt_batch(store, ks):
    """A WheelGroundTruthArray of the samples ``ks`` (what the simulator publishes)."""
    A = store.types['rgiwm_interfaces/msg/WheelGroundTruthArray']
    return store.serialize_cdr(A([_gt_sample(store, k) for k in ks]), A.__msgtype__)


def test_default_topics_cover_the_contract():
    names = {t.name: t for t in default_topics()}
    for w in ('rear_left', 'rear_right'):
        for leaf in ('encoders', 'motor_torque_command', 'ground_truth', 'controller_state',
                     'controller_diagnostics', 'torque_reference'):
            assert f'/{w}/{leaf}' in names
        assert names[f'/{w}/torque_reference'].latched
        assert not names[f'/{w}/encoders'].latched
    assert {'/vehicle/velocity', '/gear_collisions', '/clock', '/sim/diagnostics'} <= set(names)
    assert len(names) == 16
    contract = (Path(__file__).resolve().parents[4] / 'docs' / 'topics.md').read_text()
    for t in names.values():
        leaf = t.name.split('/')[-1]
        assert f'/{leaf}`' in contract or t.name in contract, t.name
        assert t.msgtype.replace('/msg/', '/') in contract, t.msgtype


def test_parse_topic_args():
    got = parse_topic_args(['rear_left/encoders', '/x/y=std_msgs/Float64',
                            '/z=std_msgs/msg/String'], latched=['/z'])
    assert got[0] == TopicSpec('/rear_left/encoders', 'sensor_msgs/msg/JointState')
    assert got[1].msgtype == 'std_msgs/msg/Float64' and not got[1].latched
    assert got[2].latched and got[2].depth == 1
    with pytest.raises(BagWriterError, match='not a topic'):
        parse_topic_args(['/unknown'])
    with pytest.raises(BagWriterError, match='twice'):
        parse_topic_args(['/clock', 'clock'])


def test_type_hashes_match_the_installed_interfaces(store):
    """rosbags' RIHS01 hashes of our types equal those rosidl generated (ROS readers check them)."""
    files = find_msg_files('rgiwm_interfaces')
    assert {f.stem for f in files} == {'GearCollision', 'WheelControllerState', 'WheelGroundTruth',
                                       'WheelControllerStateArray', 'WheelGroundTruthArray'}
    for spec in default_topics():
        pkg, _, name = spec.msgtype.split('/')
        for prefix in os.environ['AMENT_PREFIX_PATH'].split(os.pathsep):
            js = Path(prefix) / 'share' / pkg / 'msg' / f'{name}.json'
            if js.is_file():
                break
        else:
            pytest.fail(f'no installed {pkg}/msg/{name}.json')
        want = json.loads(js.read_text())['type_hashes'][0]
        assert want['type_name'] == spec.msgtype
        assert store.hash_rihs01(spec.msgtype) == want['hash_string'], spec.msgtype


def test_missing_definitions_and_existing_path(tmp_path, store):
    with pytest.raises(BagWriterError, match='AMENT_PREFIX_PATH'):
        find_msg_files('rgiwm_interfaces', prefixes=[str(tmp_path)])
    with pytest.raises(BagWriterError, match='unknown'):
        BagWriter(tmp_path / 'b', [TopicSpec('/a', 'nope_msgs/msg/Nope')], store)
    (tmp_path / 'exists').mkdir()
    with pytest.raises(BagWriterError, match='exists'):
        BagWriter(tmp_path / 'exists', default_topics(), store)


def test_default_output_dir():
    now = dt.datetime(2026, 1, 2, 3, 4, 5)
    assert default_output_dir('/b', 'paper ramp', 'proposed', now) == \
        Path('/b/20260102-030405_paper-ramp_proposed')


def test_written_bag_opens_with_rosbags_and_mcap(tmp_path, store):
    """The ground truth as recorded: batches of 10 samples (WheelGroundTruthArray), the last
    one shorter; rosbags and the mcap library read it, run.yaml counts the samples."""
    topics = [TopicSpec('/rear_left/ground_truth', 'rgiwm_interfaces/msg/WheelGroundTruthArray')]
    param = tmp_path / 'plant.yaml'
    param.write_text('/**:\n  ros__parameters:\n    gear_ratio: 4.1739\n')
    w = BagWriter(tmp_path / 'bag', topics, store, {'scenario': 's', 'method': 'proposed'},
                  attach=[param])
    run = yaml.safe_load((w.path / 'run.yaml').read_text())
    assert run['closed_cleanly'] is False and run['stop_wall_time'] is None
    n = 95
    for first in range(0, n, 10):
        w.write(0, 1_000 + first, _gt_batch(store, range(first, min(first + 10, n))))
    w.close()
    run = yaml.safe_load((w.path / 'run.yaml').read_text())
    assert run['closed_cleanly'] is True and run['scenario'] == 's'
    assert run['topics']['/rear_left/ground_truth'] == {
        'type': 'rgiwm_interfaces/msg/WheelGroundTruthArray', 'latched': False,
        'received': 10, 'written': 10, 'samples': n}
    assert (w.path / 'params' / 'plant.yaml').read_text() == param.read_text()
    with AnyReader([w.path]) as r:  # decodes from the embedded definitions alone
        vals = [x.motor_angle_rad for c, _, raw in r.messages()
                for x in r.deserialize(raw, c.msgtype).samples]
    assert vals == [float(k) for k in range(n)]
    with open(w.mcap_path, 'rb') as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 10
        (schema,) = summary.schemas.values()
        assert schema.name == 'rgiwm_interfaces/msg/WheelGroundTruthArray'
        assert schema.encoding == 'ros2msg' and b'MSG: std_msgs/Header' in schema.data
        assert b'MSG: rgiwm_interfaces/WheelGroundTruth\n' in schema.data
        (channel,) = summary.channels.values()
        assert channel.message_encoding == 'cdr'
        assert 'reliable' in channel.metadata['offered_qos_profiles']
        sizes = [len(m.data) for _, _, m in reader.iter_messages()]
    assert len(sizes) == 10 and sizes[-1] < sizes[0]   # the last batch: 5 samples


def test_flush_and_reindex_of_a_cut_file(tmp_path, store):
    """What a SIGKILL leaves (the file as flushed, plus half a chunk) is recovered up to the
    flush."""
    topics = [TopicSpec('/rear_left/ground_truth', 'rgiwm_interfaces/msg/WheelGroundTruth')]
    w = BagWriter(tmp_path / 'bag', topics, store, flush_period_s=1e9)
    for k in range(3000):
        w.write(0, 10_000 + k, _gt(store, k))
        if k == 1999:
            w.flush()
    flushed = w.mcap_path.read_bytes()
    w.close()
    full = w.mcap_path.read_bytes()
    assert full.startswith(flushed)
    # the "killed" bag: what was flushed plus a part of the next chunk, no metadata.yaml
    cut = tmp_path / 'cut'
    cut.mkdir()
    (cut / 'cut.mcap').write_bytes(full[:len(flushed) + 5000])
    assert not bag_is_readable(cut)
    res = reindex(cut)
    assert res.action == 'rebuilt' and res.messages == 2000 and res.dropped_tail_bytes == 5000
    assert not res.had_footer
    assert bag_is_readable(cut)
    with AnyReader([cut]) as r:
        vals = [r.deserialize(raw, c.msgtype).motor_angle_rad for c, _, raw in r.messages()]
        (conn,) = r.connections
        assert conn.digest == store.hash_rihs01('rgiwm_interfaces/msg/WheelGroundTruth')
    assert vals == [float(k) for k in range(2000)]
    with Reader(cut) as r:
        assert r.message_count == 2000
    assert not (cut / '.reindex').exists()
    # an intact bag is left alone, a bag without any complete record is an error
    assert reindex(w.path).action == 'intact'
    empty = tmp_path / 'empty'
    empty.mkdir()
    (empty / 'empty.mcap').write_bytes(full[:40])
    with pytest.raises(ReindexError, match='nothing can be recovered'):
        reindex(empty)
    assert reindex_main([str(empty)]) == 2
    assert reindex_main([str(cut)]) == 0


def test_flush_writes_whole_chunks_to_disk(tmp_path, store):
    topics = [TopicSpec('/g', 'rgiwm_interfaces/msg/WheelGroundTruth')]
    w = BagWriter(tmp_path / 'bag', topics, store, flush_period_s=0.0)
    size0 = w.mcap_path.stat().st_size
    w.write(0, 1, _gt(store, 0))
    assert w.maybe_flush()
    size1 = w.mcap_path.stat().st_size
    assert size1 > size0  # the chunk with the message is in the file, not in a buffer
    w.flush()  # nothing pending: no empty chunk
    assert w.mcap_path.stat().st_size == size1
    w.close()
    with Reader(w.path) as r:
        assert r.message_count == 1
    assert w.counts() == {'/g': {'received': 1, 'written': 1}}
