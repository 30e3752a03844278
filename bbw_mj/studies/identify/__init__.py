"""Plant identification from measured records: records, replay, fit, report (docs/identify.md)."""
