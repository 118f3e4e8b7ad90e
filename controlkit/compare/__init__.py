"""controlkit.compare: controllers x plants x seeds -> tidy results and plots (plots import matplotlib lazily)."""
