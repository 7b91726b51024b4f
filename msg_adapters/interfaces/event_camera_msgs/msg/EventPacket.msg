# Encoded events from an event camera; wire-compatible with
# ros-event-camera/event_camera_msgs (libcaer_driver, metavision_driver).

std_msgs/Header header
uint32 height          # sensor height, pixels
uint32 width           # sensor width, pixels
uint64 seq             # sequence number, to detect lost messages
uint64 time_base       # event time = time_base + decoded event time (ns; per encoding)
string encoding        # evt3, libcaer_cmp, libcaer, mono, trigger
bool is_bigendian      # byte order of the host that encoded the events
uint8[] events         # encoded event bytes
