# One 3D detection: hypotheses, the box around the object and an id kept across messages.
std_msgs/Header header
ObjectHypothesisWithPose[] results
BoundingBox3D bbox
string id
