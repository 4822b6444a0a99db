# The default: the paper's settings where it states them (docs/deviations.md lists every difference from the
# released code). A switch read where it applies: method=wat's smoothness term.
smooth_squared: true        # paper eq. 4: the squared DCT residual norm
