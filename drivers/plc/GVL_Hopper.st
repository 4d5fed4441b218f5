{attribute 'qualified_only'}
VAR_GLOBAL // GVL_Hopper
    stCmd : ST_HopperCmd;      // written by the PC every tick
    stState : ST_HopperState;  // read by the PC every tick
    aRing : ARRAY[0..1999] OF ST_HopperSample; // per-cycle samples
    nWatchdogCycles : UDINT := 20; // heartbeat unchanged this long -> 0 N m, latched
END_VAR
