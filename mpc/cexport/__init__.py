"""The designed controllers as generated C: export, ctypes binding, controller FMU.

``export`` writes the C tree (OSQP's generated solver for the MPC's QP plus
the runtime around it), ``binding`` loads a built tree into the Python loop,
``fmu`` wraps it as an FMI 2.0 Co-Simulation FMU. Importing does no work.
"""
