"""What is measured with the harness: ``reproduce`` / ``figures`` / ``paper`` (Table 1 and the
paper's figures against the paper's own numbers), ``scaling`` / ``scaling_report``,
``ablation``, ``search_ceiling``, ``arrival`` (how far behind the lattice an autopilot flies),
``tracker_eval``."""
