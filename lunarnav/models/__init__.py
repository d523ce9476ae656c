"""Model equations shared by the truth simulator and the flight software.

A function here is *the* model of one equation: the truth side evaluates it with true
states, the flight software with its estimates, LinCov with its partials.
"""
