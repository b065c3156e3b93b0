"""A Fast DDS profile for camera-size samples (used by ``sandswim record`` / ``play``).

Fast DDS's built-in shared-memory transport has 0.5 MB segments: a 640x480 bgr8 image (0.92 MB)
does not fit, goes over UDP in ~64 kB fragments instead, and with best-effort (sensor-data) QoS
any lost fragment loses the frame; at 100 fps about 40 % of the frames were lost that way in
bench/bag_throughput.py. This profile keeps the same two transports (SHM + UDPv4) with a 64 MB
SHM segment and 4 MB socket buffers; with it, record and play lost nothing at 100 fps.

The *sending* participant's segment is what matters, so every process of the graph that
publishes images (camera driver, simulator renderer, ``sandswim play``) should use it:
``export FASTRTPS_DEFAULT_PROFILES_FILE=$(python -c "from sandswim_ros.bag.dds import
large_sample_profile as p; print(p())")``. An explicitly set ``FASTRTPS_DEFAULT_PROFILES_FILE``
is always respected.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

PROFILE_XML = """\
<?xml version="1.0" encoding="UTF-8" ?>
<!-- sandswim: Fast DDS transports sized for 100 fps camera images (see sandswim_ros/bag/dds.py) -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>sandswim_shm</transport_id>
      <type>SHM</type>
      <segment_size>67108864</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>sandswim_udp</transport_id>
      <type>UDPv4</type>
      <sendBufferSize>4194304</sendBufferSize>
      <receiveBufferSize>4194304</receiveBufferSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="sandswim_large_samples" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>sandswim_shm</transport_id>
        <transport_id>sandswim_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
"""
ENV_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def large_sample_profile() -> Path:
    """Path of the profile XML (written once per user into the temp directory)."""
    path = Path(tempfile.gettempdir()) / f"sandswim_fastdds_large_samples_{os.getuid()}.xml"
    if not path.exists() or path.read_text() != PROFILE_XML:
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(PROFILE_XML)
        os.replace(tmp, path)
    return path


def apply_large_sample_profile(env: dict | None = None) -> str | None:
    """Point Fast DDS at the profile unless the user chose one; returns the path used (or None).

    Call before ``rclpy.init()`` (Fast DDS reads the variable when the participant is created).
    """
    env = os.environ if env is None else env
    if any(env.get(v) for v in ENV_VARS):
        return None
    path = str(large_sample_profile())
    for var in ENV_VARS:
        env[var] = path
    return path
