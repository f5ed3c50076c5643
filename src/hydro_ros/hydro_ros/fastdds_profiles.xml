<?xml version="1.0" encoding="UTF-8"?>
<!-- Fast DDS profiles of the hydro nodes (hydro_ros.middleware; docs/safety.md, "Message size").
     rmw_fastrtps's own defaults, except that readers allocate each received sample's buffer
     and free it once taken (DYNAMIC) instead of growing a pool of buffers to the largest sample
     ever received and keeping it (PREALLOCATED_WITH_REALLOC): a flood of big messages then leaves
     nothing behind. Loaded only with RMW_FASTRTPS_USE_QOS_FROM_XML=1, which also leaves the
     publication mode and data sharing to this file: they are set here as rmw_fastrtps sets them.
     Writers wait up to 10 s (not Fast DDS's 100 ms) for room in a full keep-all history: lockstep's
     backpressure (hydro_ros.node.keep_all) waits that long for a recorder or monitor that fell behind.
     Reliable writers send their periodic heartbeat every 100 ms, not Fast DDS's 3 s: a late-joining
     reader whose first acknack came before the writer had matched it (a restarted node) gets a
     transient-local sample, such as plant/time_reference, then, not up to 3 s later.
     The participant profile applies whenever this file is loaded (FASTRTPS_DEFAULT_PROFILES_FILE,
     hydro_ros.middleware): participants announce themselves every 0.5 s and are dropped by their peers 5 s after their last
     announcement (Fast DDS: every 3 s, 20 s): a killed node's readers otherwise stay matched for up
     to 20 s, and a keep-all lockstep writer (5000 samples, 5 s of a 1 kHz loop) fills up for a reader
     that will never acknowledge, then blocks and fails; a killed controller's successor is also
     refused as a second publisher for that long (hydro_ros.owner). -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="hydro participant" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseDuration>
              <sec>5</sec>
            </leaseDuration>
            <leaseAnnouncement>
              <sec>0</sec>
              <nanosec>500000000</nanosec>
            </leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
    <data_reader profile_name="hydro reader" is_default_profile="true">
      <qos>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
      <historyMemoryPolicy>DYNAMIC</historyMemoryPolicy>
    </data_reader>
    <data_writer profile_name="hydro writer" is_default_profile="true">
      <qos>
        <publishMode>
          <kind>SYNCHRONOUS</kind>
        </publishMode>
        <reliability>
          <max_blocking_time>
            <sec>10</sec>
          </max_blocking_time>
        </reliability>
        <data_sharing>
          <kind>OFF</kind>
        </data_sharing>
      </qos>
      <times>
        <heartbeatPeriod>
          <sec>0</sec>
          <nanosec>100000000</nanosec>
        </heartbeatPeriod>
      </times>
      <historyMemoryPolicy>PREALLOCATED_WITH_REALLOC</historyMemoryPolicy>
    </data_writer>
  </profiles>
</dds>
