# A point in the image plane (pixels).
float64 x
float64 y
