"""Data: the embedded sample, dataset DataModules and sensor emulation.

Batches are dicts with keys ``rgb`` (B,3,H,W float in [0, 1]), ``depth`` (B,1,H,W sensor depth in
metres, 0 = missing), ``gt`` (B,1,H,W ground truth in metres, 0 = invalid) and ``name`` (list of
sample ids).
"""
