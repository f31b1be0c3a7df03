# A 2D box in pixels: its centre pose and full width and height.
vision_msgs/Pose2D center
float64 size_x
float64 size_y
