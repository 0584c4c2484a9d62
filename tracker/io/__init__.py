"""Files and sources: recordings, dataset converters, live cameras, result files and exports."""
