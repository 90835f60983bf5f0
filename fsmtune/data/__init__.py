"""Reading and validating measured logs (docs/formats.md#csv-logs) and the bundled examples."""
from .frf import FRF, example_frf_path, load_frf_log, read_frf
from .frf_estimate import estimate_frf
from .timeseries import TimeSeries, read_timeseries

__all__ = ["FRF", "example_frf_path", "load_frf_log", "read_frf", "estimate_frf", "TimeSeries",
           "read_timeseries"]
