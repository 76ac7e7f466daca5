"""Reports of runs (Markdown; the pipeline writes one after its stages)."""
