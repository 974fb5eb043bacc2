"""Files armpipe writes and reads back: atomic writes, the tables' Parquet I/O (schemas/), the DVC stages'
hand-offs and the output folder."""
