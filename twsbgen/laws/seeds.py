"""Tune's seeds from a linear design, shared by the laws whose terms have a threshold."""


def band_gains(linear: dict, c1: float, c2: float, delta1: float, delta2: float) -> dict:
    """Gains whose threshold band reproduces the linear gains ``linear``: k = k_lin delta^(1 - c)."""
    return {"kp1": linear["kp1"] * delta1 ** (1 - c1), "kd1": linear["kd1"] * delta2 ** (1 - c2),
            "kp2": linear["kp2"] * delta1 ** (1 - c1), "kd2": linear["kd2"] * delta2 ** (1 - c2)}


def band_seed(linear, controller):
    """ANPD's band is then exactly the linear design, and NPD's slope at |e| = delta the design's."""
    c = controller
    return band_gains(linear, c.c1, c.c2, c.delta1, c.delta2)
