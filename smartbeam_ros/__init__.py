"""smartbeam_ros: piezo smart beam vibration control (PSMC+AAC vs PD) as a ROS 2 graph."""
__version__ = '0.1.0'
