"""`starnet prepare`: raw releases (one adapter per layout) -> staged Parquet tables."""
