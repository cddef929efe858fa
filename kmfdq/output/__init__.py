"""The output layer: run directories, provenance, printed reports and figures."""
