"""The scoring protocol across shift levels, the results store, aggregation, tables and figures; the CLI."""
