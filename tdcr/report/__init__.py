"""Stage 6, report: one self-contained HTML page and a JSON summary of a pipeline run."""
