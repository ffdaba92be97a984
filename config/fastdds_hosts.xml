<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile for a surface spread over several hosts (docs/surface.md,
  "Several hosts"): UDP socket buffers of 4 MB instead of the kernel's default (212 kB on
  Linux), which Fast DDS otherwise keeps. At 10 Hz a host receives bursts of several hundred
  datagrams (every master's status, pose and joint_states of a control step at once); with the
  default buffer the kernel dropped thousands of them per host and sweep (/proc/net/snmp,
  Udp RcvbufErrors), which DDS's reliable protocol then repaired only at the writer's next
  heartbeat. The kernel caps a request at net.core.rmem_max / wmem_max: raise those to 4 MB
  (sysctl) on real hosts for the profile to take effect.

  Used with ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET or static peers (rmw_fastrtps configures its
  own loopback transport for LOCALHOST, and this profile then does not apply):
      FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_hosts.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="hexapod_surface_host" is_default_profile="true">
    <rtps>
      <sendSocketBufferSize>4194304</sendSocketBufferSize>
      <listenSocketBufferSize>4194304</listenSocketBufferSize>
    </rtps>
  </participant>
</profiles>
