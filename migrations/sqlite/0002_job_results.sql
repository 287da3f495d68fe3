-- Results of finished jobs (JSON), and the time of the last progress report.
ALTER TABLE jobs ADD COLUMN result TEXT;
ALTER TABLE jobs ADD COLUMN updated_at TEXT;
