# An oriented 3D box: the pose of its centre and its full extents (metres).
geometry_msgs/Pose center
geometry_msgs/Vector3 size
