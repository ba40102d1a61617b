<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for the graph in SEVERAL PROCESSES ON ONE HOST (docs/ros.md):
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix stent_instantiation)/share/stent_instantiation/config/fastdds_large_messages.xml
  A 512 x 512 mono16 frame (524 kB + header) does not fit Fast DDS's default 512 KiB
  shared-memory segment; it then goes over UDP in fragments, and reliable delivery of
  those between processes took seconds per frame here. This profile gives shared memory a
  16 MiB segment and keeps UDP on the loopback interface only (127.0.0.1). Not needed for
  the one-process bringup. On a hospital network, use your site's DDS configuration.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="stent_instantiation" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
