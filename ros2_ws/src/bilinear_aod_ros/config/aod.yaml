# Parameters of the four nodes of the bilinear_aod graph (ros2 run ... --params-file, or
# ros2 launch bilinear_aod_ros aod.launch.py params_file:=...). The values are the nodes'
# defaults. data, checkpoint, split, behaviour (policy) and output (recorder) are launch
# arguments of aod.launch.py, which overrides them; give them here for ros2 run.
# Keys follow rclcpp's rule: "/**/policy" reaches the policy node under any namespace (/aod,
# /robot1/aod, ...); a bare "policy" would reach a node /policy only.

/**/viewpoint_server:
  ros__parameters:
    # Scene source: bop (a BOP / T-LESS dataset folder, parameter data) or bag (a scene bag,
    # parameter scene_bag).
    source: bop
    # Scene bag folder for source=bag (every view as /aod/image + /aod/viewpoint).
    scene_bag: ''
    # header.frame_id of the images and viewpoints.
    frame_id: camera
    # Requests kept waiting to be served; past that the oldest of the longest session queue is
    # dropped (counted and logged).
    max_queued: 10000
    # Widest image accepted, pixels; wider ones are dropped before use (with a warning).
    max_image_width: 4096
    # Tallest image accepted, pixels.
    max_image_height: 4096
    # Largest image data accepted, bytes; a larger sample is dropped before decoding.
    max_image_bytes: 67108864
    # Largest CDR payload accepted on every topic but the image, bytes; a larger sample is dropped
    # before decoding.
    max_message_bytes: 65536
    # Longest string field accepted (scene id, episode id, frame id, message), characters.
    max_string_length: 1024

/**/detector_stub:
  ros__parameters:
    # Score at and above which an object counts as identified (default 0.9).
    threshold: 0.9
    # Visible fraction where the visibility term starts to rise from 0.
    visib_low: 0.3
    # Visible fraction where the visibility term reaches 1.
    visib_high: 0.8
    # Visible area, as a fraction of the image, where the size term is 63 %.
    area_scale: 0.004
    # Standard deviation of the reproducible score noise.
    noise_std: 0.03
    # Seed of the score noise.
    seed: 0
    # Compute the oriented boxes (MOP2 needs them); false sends zero boxes.
    boxes: true
    # Images or viewpoints kept while waiting for their partner; the oldest are dropped.
    max_pending: 64
    # Widest image accepted, pixels; wider ones are dropped before use (with a warning).
    max_image_width: 4096
    # Tallest image accepted, pixels.
    max_image_height: 4096
    # Largest image data accepted, bytes; a larger sample is dropped before decoding.
    max_image_bytes: 67108864
    # Largest CDR payload accepted on every topic but the image, bytes; a larger sample is dropped
    # before decoding.
    max_message_bytes: 65536
    # Longest string field accepted (scene id, episode id, frame id, message), characters.
    max_string_length: 1024

/**/policy:
  ros__parameters:
    # Probability of a uniformly random action instead of the behaviour's (epsilon-noisy
    # behaviours for collecting data); 0: none.
    epsilon: 0.0
    # Name recorded in the episode events; empty: the behaviour's (bilinear, linear, oracle,
    # random, with -eps<epsilon> when noisy).
    policy_name: ''
    # Comma-separated scene ids to restrict the split to; empty: the whole split.
    scenes: ''
    # all_starts: one episode from every start view of every scene, in order (what evaluation
    # does); random: episodes seeded random (scene, start view) draws.
    schedule: all_starts
    # random: number of episodes (required); all_starts: only the first this many (0: all).
    episodes: 0
    # Seeds the random schedule and, per episode, the random and epsilon choices.
    seed: 0
    # Task variant map, mop1 or mop2; empty: the checkpoint's, else map.
    variant: ''
    # Observation side in pixels; 0: the checkpoint's, else 64.
    image_size: 0
    # Actions per episode before it fails (paper: 15).
    max_actions: 15
    # MOP: targets per episode.
    n_targets: 3
    # unidentified: episodes start where the targets are not all identified; all.
    start_views: unidentified
    # Detector threshold the schedule and the oracle assume (set it as the detector's).
    threshold: 0.9
    # Seconds to wait for a requested view and its detection before asking again once; after a
    # second timeout the episode ends with ERROR.
    view_timeout_s: 5.0
    # Seconds to wait for the viewpoint server, the detector and the recorder to appear before
    # starting anyway (with a warning).
    startup_timeout_s: 30.0
    # Seconds to wait after they appeared, so that their own discovery completes too.
    start_delay_s: 0.5
    # Wait for a subscriber of /aod/episode (the recorder) before the first episode.
    wait_for_recorder: true
    # Exit once the schedule is done (after logging the summary).
    exit_when_done: false
    # Session journal file (the open episode, for ABORTED after a crash); empty:
    # ~/.cache/bilinear_aod/policy-domain<ROS_DOMAIN_ID>.json.
    journal: ''
    # Write the final summary (SR, APL, every episode, step latencies) here as JSON.
    summary_file: ''
    # Torch device of the Q-network.
    device: cpu
    # Where Q-values are computed: auto (ONNX Runtime where installed and checked against
    # PyTorch, else PyTorch), onnxruntime or eager (PyTorch).
    backend: auto
    # Torch CPU threads (0: torch's default).
    torch_threads: 1
    # Compute the decision on a view as soon as its image and viewpoint are here, while the
    # detector works on the same view in its own process (MAP, MOP1); off where the detector
    # runs in this node's process and thread.
    decide_early: true
    # Run an episode only while a recorder is matched on /aod/episode and acknowledges the events:
    # wait for one before each episode, and pause (not fail) when it disappears, closing the
    # episode in flight ABORTED and running it again once a recorder is back.
    require_recorder: false
    # require_recorder: seconds the recorder has to acknowledge the last episode's events before
    # the next episode starts; a recorder that does not is taken as gone (a killed one stays
    # matched until its lease expires).
    recorder_ack_timeout_s: 1.0
    recorder_confirm_every: 20
    # require_recorder: seconds that must also pass between two confirmations (0: by the
    # episode count alone).
    recorder_confirm_period_s: 5.0
    # Widest image accepted, pixels; wider ones are dropped before use (with a warning).
    max_image_width: 4096
    # Tallest image accepted, pixels.
    max_image_height: 4096
    # Largest image data accepted, bytes; a larger sample is dropped before decoding.
    max_image_bytes: 67108864
    # Largest CDR payload accepted on every topic but the image, bytes; a larger sample is dropped
    # before decoding.
    max_message_bytes: 65536
    # Longest string field accepted (scene id, episode id, frame id, message), characters.
    max_string_length: 1024

/**/episode_recorder:
  ros__parameters:
    # Comma-separated relative topic names to record; empty: every topic of the graph.
    topics: ''
    # Chunk compression: zstd, lz4 or none.
    compression: zstd
    # Uncompressed bytes after which a chunk is closed.
    chunk_size: 262144
    # Seconds of log time after which a chunk is closed even if it is small.
    max_chunk_duration_s: 1.0
    # Also fsync every chunk (survives power loss, not only a crash).
    fsync: false
    # Messages the writer queue holds while the writer thread is busy (overflow is counted).
    queue_messages: 10000
    # Payload bytes the writer queue holds at most.
    queue_bytes: 1073741824
    # Refuse (count and log) a message that does not decode as its schema says.
    check_decoding: true
    # Seconds between the loss-count records written into the bag while the counts change.
    status_period_s: 1.0
    # Seconds without a message after which the open chunk is closed and handed to the OS
    # (what arrives after its episode's END is on disk too); 0: only at terminal events.
    flush_idle_s: 0.5
