{attribute 'pack_mode' := '1'}
TYPE ST_HopperCmd :
STRUCT
    nHeartbeat : UDINT; // incremented by the PC every tick; the PLC watchdog watches it
    bEnable : BOOL; // drives enabled; a rising edge also re-arms a tripped watchdog
    nMode : USINT; // 0 torque, 1 position
    fTauHip : LREAL; // hip torque set-point at the actuator output [N m]
    fTauKnee : LREAL; // knee torque set-point [N m]
    fPosHip : LREAL; // hip position set-point (mode 1) [rad]
    fPosKnee : LREAL; // knee position set-point (mode 1) [rad]
    fTorqueLimit : LREAL; // the PLC clamps both set-points to +-this [N m]
END_STRUCT
END_TYPE
