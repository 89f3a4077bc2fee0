"""Reading staged data: DuckDB queries, sample pictures, animations, traffic statistics."""
