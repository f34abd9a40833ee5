# Benchmarks (bench/): ours beside a peer on this machine. `make bench-setup` (run by the
# targets below) installs the [bench] extra and Debian's cyclonedds-tools (ddsperf, the C
# round-trip floor of the graph benchmark; root only, else that row is left out).
# The console script, not `python -m bilinear_aod`: the async vector envs start worker
# processes by spawning, which re-imports the main module.
BILINEAR_AOD ?= .venv/bin/bilinear-aod

.PHONY: bench bench-quick bench-setup

## bench-setup: the [bench] extra into .venv, and ddsperf where apt can install it
bench-setup:
	bash scripts/setup.sh --test
	@command -v ddsperf >/dev/null || { \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && apt-get install -y -qq --no-install-recommends cyclonedds-tools; \
	  else echo 'bench-setup: not root, no ddsperf (its row is left out)'; fi; }

## bench: every benchmark at full scale; writes bench/results.md (tens of minutes)
bench: bench-setup
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BILINEAR_AOD) bench

## bench-quick: every benchmark with fewer repetitions (minutes, noisier); prints only
bench-quick: bench-setup
	ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST $(BILINEAR_AOD) bench --quick
