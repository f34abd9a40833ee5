# A request to serve one view of one scene: starts an episode's first view, or teleoperates.
# Published by the policy (episode start) or by a user; served by viewpoint_server on
# /aod/image + /aod/viewpoint with the same episode_id and step.

std_msgs/Header header
# Episode this view belongs to; free text, empty for a teleoperation request.
string episode_id
# Step counter within the episode (0 for the start view).
uint32 step
# Scene id as the scene source names it (BOP folder name, e.g. "000001").
string scene_id
# View index on the 7 x 18 grid: elevation_row * 18 + azimuth_col (0..125).
uint16 index
