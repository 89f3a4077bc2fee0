"""`starnet sample`: windows, sample tables, the tensor store; predict's inference windows."""
