"""Entry points of studies and benchmarks (one module per subcommand)."""
