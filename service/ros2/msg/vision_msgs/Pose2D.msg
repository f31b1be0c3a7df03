# A position in the image plane and a rotation about it (radians).
Point2D position
float64 theta
