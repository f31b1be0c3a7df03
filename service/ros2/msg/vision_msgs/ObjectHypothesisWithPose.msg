# A class hypothesis together with the object's pose and its uncertainty.
ObjectHypothesis hypothesis
geometry_msgs/PoseWithCovariance pose
