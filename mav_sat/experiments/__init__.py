"""Experiments built on both halves (the learning core and the onboard controller), by kind:
``harness`` (the machinery: the sweep engine, stored results and their provenance, the
README's results table, real firmware in network namespaces, the mission runner) and
``studies`` (what is measured with it: the paper's reproduction and figures, scaling, the
ablation, the search ceiling, arrival, the tracker's evaluation)."""
