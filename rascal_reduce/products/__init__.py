"""What a reduction writes and reads back: the output folder and its tables, the summary,
export, the report and the inspection of a flight log (docs/outputs.md)."""
