<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS participant profile of the uwr processes (FASTRTPS_DEFAULT_PROFILES_FILE; the
  launcher and the test suite set it unless it is set already).

  A participant that starts while others already run is often not discovered by them until
  their next periodic announcement: 3 s by default (measured here: a trajectory node started
  next to a running controller delivered nothing for 3.3 s, in most runs). Announcing every
  0.5 s bounds that wait. The lease (how long a silent participant is kept) stays 20 s.
  rmw_fastrtps still applies ROS_AUTOMATIC_DISCOVERY_RANGE over this profile.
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
</profiles>
