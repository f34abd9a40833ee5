# What the detector made of one image: published by detector_stub on /aod/detection.
# One entry per object annotated in the view; the arrays are parallel.

std_msgs/Header header
string episode_id
uint32 step
string scene_id
# View index of the image these detections come from (0..125).
uint16 view_index
# Object ids (BOP obj_id).
uint16[] object_ids
# Identification score in [0, 1].
float32[] scores
# True where score >= threshold.
bool[] identified
# Oriented box of each object's visible pixels (zero size where nothing is visible).
OrientedBox[] boxes
# Score threshold the identified flags were computed with.
float32 threshold
