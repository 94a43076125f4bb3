"""Offline reliability from flight logs (the paper's global level).

logs -> profile (OP, KL convergence: kl) -> partitions (cells, exact masses) -> verdicts
(closed-loop verifier per cell, executor: local pool / Ray, resumable cache) -> estimate
(pfd, bootstrap bound) beside montecarlo (Clopper-Pearson) and verified_mc (Monte Carlo's
draws, each proven safe by a cell around it or counted failing); partition_estimate (the
default: coarse partitions, OP mass x the share of their sampled sub-cells not proven safe,
with a bootstrap that refits the OP), tied together by assess and written by report.
docking: the BlueROV2 system (fast_engine: its affine-form verifier over a
whole mission); reference: a system with a known answer.
Nothing is imported here: import the modules you need.
"""
