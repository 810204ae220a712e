"""Campaign files (HDF5, NeXus-flavoured), the calibration plan, import/export."""
