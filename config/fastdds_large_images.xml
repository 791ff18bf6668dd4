<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS participant profile for full-size camera images (KITTI 1242x375 bgr8 is 1.4 MB a
  frame, 1920x1080 is 6.2 MB).

  Why: with Fast DDS's default transports a message that large is fragmented into ~64 kB UDP
  datagrams and the default shared-memory segment (0.5 MB) cannot hold it, so most frames are lost
  between two processes on one machine (measured: 2 of 5 KITTI frames arrive, 0-1 of 5 at 1080p).
  A shared-memory transport with 32 MB segments carries whole images between processes on the
  same host; UDPv4 stays for discovery and for peers on other hosts.

  It is the *publisher's* transport that matters (a camera driver, rtm3d-play, the rtm3d node's
  debug_image), so give this file to those processes:

      export FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_images.xml   # Fast DDS 2.x (Jazzy)
      export FASTDDS_DEFAULT_PROFILES_FILE=/path/to/fastdds_large_images.xml    # Fast DDS 3.x

  rtm3d-play sets both for itself unless already set (its opt-out flag is no-large-data-profile), and
  launch/rtm3d.launch.py sets them for the node. The profile is the default participant profile,
  so it applies to every participant of a process that reads it. Accepted by Fast DDS 2.14 (the
  one in ROS 2 Jazzy) and 3.x.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>rtm3d_shm_large</transport_id>
      <type>SHM</type>
      <!-- 32 MB: several 1080p bgr8 frames in flight per publisher; the memory is taken from
           /dev/shm only as it is used. -->
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>rtm3d_udpv4</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>

  <participant profile_name="rtm3d_large_images" is_default_profile="true">
    <rtps>
      <!-- Only the transports above: the built-in ones would add the 0.5 MB SHM segment again. -->
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>rtm3d_shm_large</transport_id>
        <transport_id>rtm3d_udpv4</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
