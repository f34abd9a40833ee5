# A rotated rectangle around an object's visible pixels, in image pixel coordinates.

# Box centre, pixels from the image's top-left corner.
float32 center_x
float32 center_y
# Side lengths, pixels.
float32 width
float32 height
# Rotation of the width side from the image x axis, degrees (OpenCV minAreaRect convention).
float32 angle_deg
