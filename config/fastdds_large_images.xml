<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for large images between processes (docs/ros.md, "Large images between
  processes"). stent_instantiation_bringup, the node scripts and the launch files set it
  for their own processes unless FASTRTPS_DEFAULT_PROFILES_FILE, FASTDDS_DEFAULT_PROFILES_FILE
  or FASTDDS_BUILTIN_TRANSPORTS is set. A driver in another process sets it too:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix stent_instantiation)/share/stent_instantiation/config/fastdds_large_images.xml
  A 512 x 512 mono16 frame (524 kB with its header) does not fit Fast DDS's default 512 KiB
  shared-memory segment, which the PUBLISHING process allocates its samples in; it then
  goes over UDP in 64 kB fragments, and a best-effort reader (the ingest node's default
  image_qos: sensor_data) lost about a third of the frames at 15 fps here. This profile
  gives shared memory a 16 MiB segment (about 30 frames) and keeps Fast DDS's UDPv4
  transport on every interface as without a profile (other hosts still reach the graph;
  ROS_AUTOMATIC_DISCOVERY_RANGE still applies).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_images</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_default</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="stent_instantiation_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_images</transport_id>
        <transport_id>udp_default</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
