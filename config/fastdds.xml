<?xml version="1.0" encoding="UTF-8" ?>
<!--
  smartbeam_ros: the Fast DDS profile every process of a smartbeam graph gets
  (graph.ros_env sets FASTDDS_DEFAULT_PROFILES_FILE to this file unless you
  set FASTDDS_DEFAULT_PROFILES_FILE or FASTRTPS_DEFAULT_PROFILES_FILE yourself;
  for a hand-started graph export it as docs/graph.md shows).

  Why: a reliable writer learns that its readers have a sample only from their
  acknowledgements, which answer its heartbeats; Fast DDS's default heartbeat
  period is 3 s. In lockstep (keep-all) a writer's history holds at most 5000
  unacknowledged samples, so at more than about 1,600 steps/s it filled within
  one period and publishing failed ("cannot publish data"); and the end of
  every run waited up to a period for the last acknowledgement
  (wait_for_all_acked). A 20 ms period bounds both. Everything else
  (reliability, history, depth) still comes from each node's ROS QoS.
-->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <data_writer profile_name="smartbeam_writer" is_default_profile="true">
      <times>
        <heartbeat_period>
          <sec>0</sec>
          <nanosec>20000000</nanosec>
        </heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
