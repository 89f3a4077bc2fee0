"""`starnet fit`: the training loop, its losses, torchrun, the training curve."""
