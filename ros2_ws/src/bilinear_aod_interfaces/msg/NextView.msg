# The policy's decision: the action it took and the view it asks for next.
# Published by policy on /aod/next_view; served by viewpoint_server.

# Action directions, in action-id order.
uint8 LEFT=0
uint8 RIGHT=1
uint8 UP=2
uint8 DOWN=3

std_msgs/Header header
string episode_id
# Step counter of the view this request asks for (1 for the first move).
uint32 step
string scene_id
# Index of the view the decision was made at (0..125).
uint16 current_index
# Action id in the policy's action space: direction * n_step_sizes + (step_size - 1).
uint16 action_id
# One of LEFT, RIGHT, UP, DOWN.
uint8 direction
# Grid cells to move in that direction (1 for the 4-action variants, 1..4 for MAP).
uint8 step_size
# View index the move lands on; the grid clamps at the top and bottom rows (0..125).
uint16 requested_index
# Q-value of every action at the current view, in action-id order (empty for non-learned
# behaviour policies).
float32[] q_values
