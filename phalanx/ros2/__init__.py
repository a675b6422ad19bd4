"""ROS 2 at the edge, without ROS 2 installed: messages as CDR through rosbags' type store
(:mod:`.messages`) and how rmw_zenoh lays a node out on Zenoh (:mod:`.graph`). No Zenoh here:
the sessions are in :mod:`phalanx.runtime.ros2_node` and :mod:`phalanx.runtime.ros2_port`."""
