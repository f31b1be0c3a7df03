# One class hypothesis: the class identifier and its score (vision_msgs 4.x, ROS 2 Humble/Jazzy).
string class_id
float64 score
