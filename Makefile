# Benchmarks (bench/): ours beside a peer on this machine. Needs the [bench] extra:
#   .venv/bin/pip install -e '.[bench]'
# The console script, not `python -m bilinear_aod`: the async vector envs start worker
# processes by spawning, which re-imports the main module.
BILINEAR_AOD ?= .venv/bin/bilinear-aod

.PHONY: bench bench-quick

## bench: every benchmark at full scale; writes bench/results.md (tens of minutes)
bench:
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BILINEAR_AOD) bench

## bench-quick: every benchmark with fewer repetitions (minutes, noisier); prints only
bench-quick:
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BILINEAR_AOD) bench --quick
