"""Benchmarks that print numbers: `python -m unizero_mt.bench {model,search,collect,train,gpu}`."""
