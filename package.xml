<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>e2depth_ros</name>
  <version>0.1.0</version>
  <description>Dense metric monocular depth from event cameras in ROS 2: E2Depth (Hidalgo-Carrio et al., 3DV 2020), a recurrent UNet on 50 ms voxel grids, publishing 32FC1 depth in metres.</description>
  <maintainer email="e2depth_ros@example.com">e2depth_ros maintainers</maintainer>
  <license>MIT</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <!-- depth_lifecycle_node (rclpy.lifecycle) and launch/depth.launch.py -->
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- event interfaces; built from msg_adapters/interfaces/ when not installed otherwise -->
  <exec_depend>dvs_msgs</exec_depend>
  <exec_depend>event_camera_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- compiled event decoders (msg_adapters.kernels); without it the slower numpy decoders run -->
  <exec_depend>python3-numba</exec_depend>
  <!-- rosdep key for the system package; python3-pytorch-pip is the pip alternative -->
  <exec_depend>python3-torch</exec_depend>
  <!-- pictures (replay video and PNG frames, predict PNGs, the demo strip): colour maps, text and PNG; mp4
       also needs PyAV (pip install av, no rosdep key); without them only those options stop, with a clear message -->
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-pil</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>ros2launch</test_depend>
  <test_depend>ros2run</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
