"""Tests of the limb-mpc command line and of the package's front door (limb_mpc/)."""
