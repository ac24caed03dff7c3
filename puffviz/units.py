"""Units for people: the engine and every file it writes are SI; pictures, plots and readouts show these.

Multiply an SI value by the factor to get the display unit (``x2 * CM2`` is <X²> in cm²).
"""

CM = 100.0      # m -> cm; m/s -> cm/s
CM2 = 1e4       # m² -> cm²; m²/s² -> cm²/s²
MS = 1e3        # s -> ms
UM = 1e6        # m -> µm
