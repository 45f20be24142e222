"""The solve layer: the adapter interface every back-end implements and the contract tests."""
