"""Experiments built on both halves: closed-loop missions (sitl + controllers), the paper's
Table 1 and figures, sweeps on a process pool or Ray, the scaling study and the ablation.
"""
