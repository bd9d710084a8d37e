"""Fine crack widths from close-ups beside a marker of known size."""
