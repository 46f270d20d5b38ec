<?xml version="1.0" encoding="UTF-8"?>
<!--
  Fast DDS profile for running the pipeline on one machine: camera frames (1-2 MB each, several
  per burst) go through a shared-memory segment large enough to hold them whole, instead of being
  fragmented into UDP datagrams that overflow the default socket buffers and get dropped.
  UDP is kept, bound to loopback only, for discovery and anything SHM cannot carry.
  Used by `minebl run`, `minebl demo` and the tests via FASTRTPS_DEFAULT_PROFILES_FILE.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>minebl_shm</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
      <!-- A writer whose reader's port stops answering (its process was killed) waits this long
           before treating the port as dead; Fast DDS's default of 1000 ms stalls every other
           subscriber of that writer meanwhile (`minebl run` restarts a killed node in < 2 s). -->
      <healthy_check_timeout_ms>100</healthy_check_timeout_ms>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>minebl_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="minebl_localhost" is_default_profile="true">
    <rtps>
      <!-- A participant that restarts (minebl run after a crash) is often matched only at the next
           periodic announcement, not by its initial ones: announce every 0.5 s (default 3 s), and
           forget a dead participant after 4 s (default 20 s). Measured: a killed node's poses
           came back after up to 3.3 s with the defaults, under 1.3 s with these. -->
      <builtin>
        <discovery_config>
          <leaseDuration><sec>4</sec><nanosec>0</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
      <useBuiltinTransports>false</useBuiltinTransports>
      <userTransports>
        <transport_id>minebl_shm</transport_id>
        <transport_id>minebl_udp_loopback</transport_id>
      </userTransports>
    </rtps>
  </participant>
</profiles>
