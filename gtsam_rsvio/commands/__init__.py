"""click commands of ``gtsam-rsvio``, one module each, registered in ``gtsam_rsvio.cli``."""
