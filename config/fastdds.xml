<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the uwr processes (FASTRTPS_DEFAULT_PROFILES_FILE; the
  launcher and the test suite set it unless it is set already).

  A participant that starts while others already run is often not discovered by them until
  their next periodic announcement: 3 s by default (measured here: a trajectory node started
  next to a running controller delivered nothing for 3.3 s, in most runs). Announcing every
  0.5 s bounds that wait. The lease (how long a silent participant is kept) stays 20 s.
  rmw_fastrtps still applies ROS_AUTOMATIC_DISCOVERY_RANGE over this profile.

  A reliable writer learns that its readers have everything only from their replies to its
  heartbeats: every 3 s by default. A node that stops waits for those acknowledgements (its
  last report must arrive), so each stop took 2.8-2.9 s, measured in every node of a 1 s
  lockstep run (a 4.7 s run of which 3.0 s was stopping). A heartbeat every 0.1 s makes it
  0.2 s; lost samples are repaired sooner too. The ROS QoS of each topic still applies.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="uwr_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <leaseDuration><sec>20</sec><nanosec>0</nanosec></leaseDuration>
          <leaseAnnouncement><sec>0</sec><nanosec>500000000</nanosec></leaseAnnouncement>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="uwr_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
