"""The pulse's physics: the spectrum, the stretcher/compressor phase, SPM, the temporal profile, FROG traces, the optimum and the laser's ranges."""
