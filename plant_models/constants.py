"""Physical constants of air and the ISO 6358 reference state (SI)."""

P_ATM = 101325.0        # standard atmosphere, Pa
T_REF = 293.15          # ISO 6358 / ISO 8778 reference temperature (ANR), K
RHO_REF = 1.185         # density of air at the ANR reference state, kg/m^3 (ISO 8778)
R_AIR = 287.05          # specific gas constant of dry air, J/(kg K)
GRAVITY = 9.81          # m/s^2
