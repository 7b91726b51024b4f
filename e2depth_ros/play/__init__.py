"""``e2depth play``: publish a bag's messages on their topics with their recorded timing.

``source``: bag messages as CDR bytes, per topic, in a time window (ROS 1 bags converted);
``qos``: the publisher QoS of each topic, chosen as rosbag2 does; ``schedule``: bag time
to wall time at a rate, and how far behind it ran; ``player``: the rclpy publishers and
the loop; ``cli``: the command line.
"""
