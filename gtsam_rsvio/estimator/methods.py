"""The comparison systems of the paper, on the same front end and back end (a light module the
CLI can import without loading gtsam)."""

METHODS = ("ctrl-vio", "ctrl-vio-margimu", "gs", "rs-constvel")
