// MAIN (1 kHz PLC task): the layer below the PC. Reference implementation for TwinCAT 3;
// the Python emulation in drivers/plc_emulator.py follows it line by line.
PROGRAM MAIN
VAR
    nLastHeartbeat : UDINT;
    nSameHeartbeat : UDINT;
    bWatchdogTripped : BOOL := TRUE;   // start tripped: the PC must enable explicitly
    bEnablePrev : BOOL;
    fTauHip, fTauKnee : LREAL;
    fbHip, fbKnee : FB_SeriesClutchedAxis; // drive access; converts motor <-> output (gear 19)
END_VAR

GVL_Hopper.stState.nCycle := GVL_Hopper.stState.nCycle + 1;

// --- heartbeat watchdog: no change for nWatchdogCycles -> 0 N m, latched ---------------------
IF GVL_Hopper.stCmd.nHeartbeat = nLastHeartbeat THEN
    nSameHeartbeat := nSameHeartbeat + 1;
ELSE
    nSameHeartbeat := 0;
    nLastHeartbeat := GVL_Hopper.stCmd.nHeartbeat;
END_IF
IF nSameHeartbeat >= GVL_Hopper.nWatchdogCycles THEN
    bWatchdogTripped := TRUE;
END_IF
// re-arm only on a rising edge of bEnable with a live heartbeat
IF GVL_Hopper.stCmd.bEnable AND NOT bEnablePrev AND nSameHeartbeat = 0 THEN
    bWatchdogTripped := FALSE;
END_IF
bEnablePrev := GVL_Hopper.stCmd.bEnable;

// --- torque clamp, independent of the PC's ----------------------------------------------------
fTauHip := LIMIT(-GVL_Hopper.stCmd.fTorqueLimit, GVL_Hopper.stCmd.fTauHip, GVL_Hopper.stCmd.fTorqueLimit);
fTauKnee := LIMIT(-GVL_Hopper.stCmd.fTorqueLimit, GVL_Hopper.stCmd.fTauKnee, GVL_Hopper.stCmd.fTorqueLimit);
IF bWatchdogTripped OR NOT GVL_Hopper.stCmd.bEnable OR GVL_Hopper.stState.bEstop THEN
    fTauHip := 0.0;
    fTauKnee := 0.0;
END_IF
fbHip(fTorqueOutput := fTauHip);    // output torque / 19 -> motor torque
fbKnee(fTorqueOutput := fTauKnee);

// --- state --------------------------------------------------------------------------------------
GVL_Hopper.stState.nHeartbeatEcho := nLastHeartbeat;
GVL_Hopper.stState.bWatchdogTripped := bWatchdogTripped;
GVL_Hopper.stState.fPosHip := fbHip.fPosOutput;    // motor position / 19
GVL_Hopper.stState.fPosKnee := fbKnee.fPosOutput;
GVL_Hopper.stState.fVelHip := fbHip.fVelOutput;
GVL_Hopper.stState.fVelKnee := fbKnee.fVelOutput;
GVL_Hopper.stState.fTauHip := fbHip.fTorqueOutputActual;  // motor torque * 19
GVL_Hopper.stState.fTauKnee := fbKnee.fTorqueOutputActual;

// --- ring buffer: one sample per cycle, lossless even when a PC tick is late ----------------
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].nCycle := GVL_Hopper.stState.nCycle;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fPosHip := GVL_Hopper.stState.fPosHip;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fPosKnee := GVL_Hopper.stState.fPosKnee;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fVelHip := GVL_Hopper.stState.fVelHip;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fVelKnee := GVL_Hopper.stState.fVelKnee;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fTauHip := fTauHip;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].fTauKnee := fTauKnee;
GVL_Hopper.aRing[GVL_Hopper.stState.nRingWrite MOD 2000].nContact := GVL_Hopper.stState.nContact;
GVL_Hopper.stState.nRingWrite := GVL_Hopper.stState.nRingWrite + 1;
