# Where the camera is: published by viewpoint_server on /aod/viewpoint with the same stamp as
# the /aod/image it describes.

std_msgs/Header header
string episode_id
uint32 step
string scene_id
# View index on the 7 x 18 grid: elevation_row * 18 + azimuth_col (0..125).
uint16 index
# Camera elevation above the table plane, degrees (15..75).
float32 elevation_deg
# Camera azimuth about the scene's up axis, degrees [0, 360).
float32 azimuth_deg
# Image id of the source image in the scene (BOP image id).
uint32 image_id
