# A batch of DVS events, as recorded in MVSEC and published by rpg_dvs_ros.

std_msgs/Header header

uint32 height         # image height, pixels
uint32 width          # image width, pixels

Event[] events
