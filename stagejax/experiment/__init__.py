"""Running the study: `runner.Runner` (direct / continuation / eval over cached artifacts),
`artifacts` (atomic writes, DONE markers, resume), `provenance`, `progress` (ETA lines,
timings), `stats` (Wilson intervals) and `report` (tables and plots from CSVs)."""
