"""A controller from an installed package: it brakes to rest with the steering held, whatever the others
do."""

import numpy as np


class Brake:
    def __init__(self, spec):
        self.spec = spec

    def step(self, state, inbox, step):
        return np.array([np.clip(-state[3] / 0.1, -self.spec.a_max, self.spec.a_max), 0.0])


def make(scenario, vehicle_id, reference):
    return Brake(scenario.vehicle)
