"""`uvs batch`: many logs replayed, one task per log, on this machine's process pool or on a Dask
cluster; every OUT in one folder, a summary table (batch.csv, batch.json) and one exit code.

inputs (which logs, which OUT names) → task (one log: replay, checks; runs in a worker) →
engines (where the tasks run) → command (OUT renamed into place, summary, exit code).
"""
