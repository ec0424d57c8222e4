"""suitlink.fusion"""

#: The filters ``suitlink fuse`` and :func:`suitlink.fusion.offline.fuse` offer (kept here, free
#: of numpy, so the command line can list them without importing the filters).
FILTERS = ("ekf", "ekf-fixed", "euler6")
