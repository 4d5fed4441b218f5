{attribute 'pack_mode' := '1'}
TYPE ST_HopperSample :
STRUCT
    nCycle : UDINT; // PLC cycle of the sample
    fPosHip : LREAL; // [rad]
    fPosKnee : LREAL; // [rad]
    fVelHip : LREAL; // [rad/s]
    fVelKnee : LREAL; // [rad/s]
    fTauHip : LREAL; // applied [N m]
    fTauKnee : LREAL; // applied [N m]
    nContact : USINT; // switch bits
END_STRUCT
END_TYPE
