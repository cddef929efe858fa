"""Reference code the tests share with the benchmarks: written independently of kmfdq."""
