{attribute 'pack_mode' := '1'}
TYPE ST_HopperState :
STRUCT
    nCycle : UDINT; // PLC task cycle counter (1 kHz): the measurement's sequence number
    nHeartbeatEcho : UDINT; // the last heartbeat the PLC saw
    fPosHip : LREAL; // hip angle at the actuator output [rad]
    fPosKnee : LREAL; // knee angle [rad]
    fVelHip : LREAL; // hip velocity [rad/s]
    fVelKnee : LREAL; // knee velocity [rad/s]
    fTauHip : LREAL; // hip torque at the output, from the drive [N m]
    fTauKnee : LREAL; // knee torque [N m]
    nContact : USINT; // foot switches, one bit each (3 switches)
    bEstop : BOOL; // e-stop input (TRUE = pressed)
    bWatchdogTripped : BOOL; // heartbeat watchdog tripped: 0 N m until re-enable
    nDriveStatusHip : UINT; // drive status word (0 = ok)
    nDriveStatusKnee : UINT; // drive status word (0 = ok)
    nRingWrite : UDINT; // samples written to the ring so far (index = n mod size)
END_STRUCT
END_TYPE
