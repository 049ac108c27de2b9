"""The FlowVLA paper's experiments: the ablation, joint and convergence sweeps
(``sweeps``, driven by ``scripts/*_sweep.py``), the convergence analysis and the paper's
leaderboard pages. The top floor, beside ``commands``: it may import any layer below.
"""
