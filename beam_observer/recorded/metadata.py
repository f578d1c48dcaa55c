"""rosbag2's ``metadata.yaml`` (version 8, what Jazzy writes): the writer's and `recover`'s."""

import contextlib
import os
from pathlib import Path

METADATA_VERSION = 8        # what Jazzy's rosbag2 writes (rosbag2_storage BagMetadata)


def qos_yaml(reliable=True, depth=1000):
    """Return the ``offered_qos_profiles`` text of metadata version 8 (one profile)."""
    from rosbags.rosbag2.metadata import dump_qos_v8
    return dump_qos_v8([default_qos(reliable, depth)])


def default_qos(reliable=True, depth=1000):
    """Return a rosbags ``Qos`` (reliable or best effort, volatile, keep last `depth`)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)
    unset = QosTime(sec=0, nsec=0)        # RMW_DURATION_UNSPECIFIED: the default
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=QosDurability.VOLATILE, deadline=unset, lifespan=unset,
               liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=unset,
               avoid_ros_namespace_conventions=False)


def bag_metadata(file_names, topics, custom_data=None):
    """
    Return the ``rosbag2_bagfile_information`` of version 8 (as rosbags writes it).

    Parameters
    ----------
    file_names : list of str
        The MCAP files, plain names inside the bag directory.
    topics : list of dict
        Per channel: ``name``, ``type``, ``offered_qos_profiles`` (text),
        ``type_description_hash``, ``message_count``, ``start`` and ``end``
        (log times, ns; None without messages).
    custom_data : dict, optional
        ``custom_data`` (str to str).

    """
    starts = [t['start'] for t in topics if t['message_count']]
    ends = [t['end'] for t in topics if t['message_count']]
    start = min(starts) if starts else 0
    duration = max(ends) - start if ends else 0
    count = sum(t['message_count'] for t in topics)
    return {'rosbag2_bagfile_information': {
        'version': METADATA_VERSION, 'storage_identifier': 'mcap',
        'relative_file_paths': list(file_names),
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t['name'], 'type': t['type'],
                                'serialization_format': 'cdr',
                                'offered_qos_profiles': t['offered_qos_profiles'],
                                'type_description_hash': t['type_description_hash']},
             'message_count': t['message_count']} for t in topics],
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}
                  for name in file_names],
        'custom_data': dict(custom_data) if custom_data else None,
        'ros_distro': 'rosbags'}}


def dump_metadata(metadata):
    """Return the YAML text of `bag_metadata`'s dict."""
    import yaml
    return yaml.safe_dump(metadata, default_flow_style=False, sort_keys=True)


def write_metadata(directory, metadata):
    """
    Write ``metadata.yaml`` into `directory` (a temporary name, then renamed).

    A ``metadata.yaml.tmp`` already there (a link planted to a file
    elsewhere, or a stale one) is removed first, never written through.
    """
    path = Path(directory) / 'metadata.yaml'
    tmp = path.with_name('metadata.yaml.tmp')
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644)
    with open(fd, 'w', encoding='utf-8') as fh:
        fh.write(dump_metadata(metadata))
    os.replace(tmp, path)
