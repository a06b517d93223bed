"""Safety layer: forecast collision detector, ISO/TS 15066 SSM and the speed-cap shield."""
