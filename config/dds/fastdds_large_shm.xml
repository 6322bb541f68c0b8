<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile for the stack: a shared-memory segment that holds several 640x360 bgr8
     images (691 kB each). With the default 512 KiB segment, 27-44 % of the camera frames were
     lost between processes (benchmarks/bench_recording.py, docs/user_guide.md's known limitations). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="uav_landing_stack" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large</transport_id>
        <transport_id>udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
