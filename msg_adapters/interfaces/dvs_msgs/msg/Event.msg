# A single event from a dynamic vision sensor; wire-compatible with
# uzh-rpg/rpg_dvs_ros and ros-event-camera/dvs_msgs (ROS 2 definition).
# (0, 0) is the top-left corner of the image.

uint16 x
uint16 y
builtin_interfaces/Time ts
bool polarity
