# Episode bookkeeping: published by policy on /aod/episode at the start, after every step and
# at the end of each episode; recorded into the bag so that episodes can be rebuilt offline.

uint8 START=0
uint8 STEP=1
uint8 END=2
# The episode could not go on (unknown scene, out-of-range index, lost node); see message.
uint8 ERROR=3
# The episode was cut short (policy restarted, shutdown); never counted as success or failure.
uint8 ABORTED=4

std_msgs/Header header
string episode_id
# One of START, STEP, END, ERROR, ABORTED.
uint8 event
string scene_id
# Target object ids of the episode (one for MAP, several for MOP).
uint16[] target_ids
# Actions taken so far in this episode.
uint32 step
# Current view index (0..125).
uint16 view_index
# Action id taken to reach view_index (STEP events; 0 otherwise).
uint16 action_id
# Reward received for that action (+1 success, -1 failure at the last step, 0 otherwise).
float32 reward
# For each target, whether it has been identified so far (parallel to target_ids).
bool[] identified
# END: whether every target was identified.
bool success
# END: number of actions taken.
uint32 path_length
# Name of the behaviour policy (e.g. "bilinear", "random", "oracle").
string policy
# Human-readable detail; the error text for ERROR and ABORTED.
string message
