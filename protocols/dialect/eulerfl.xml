<?xml version="1.0"?>
<mavlink>
  <!-- Project dialect of the eulerfl SITL stack: MAVLink common plus three messages.         -->
  <!-- common.xml, standard.xml and minimal.xml beside this file are verbatim copies of the     -->
  <!-- ones shipped with pymavlink 2.4.50, vendored so that the generated module (and its CRC   -->
  <!-- extras) depend on this directory only. Regenerate with `python -m protocols.dialect`.     -->
  <!-- Message id range 42500 - 42599 (free in common and in pymavlink's all.xml; ICAROUS uses   -->
  <!-- 42000 - 42099).                                                                          -->
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <messages>
    <message id="42500" name="WIND_MOMENT_ESTIMATE">
      <description>Adaptive estimate of the aerodynamic (wind) moment acting on the body, A_hat of the Euler-angle feedback-linearizing controller, and the true moment when the sender knows it (simulation).</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (time since system boot; in lockstep the simulator's time).</field>
      <field type="float[3]" name="estimate" units="N.m">Estimated moment A_hat about the body FRD axes x, y, z.</field>
      <field type="float[3]" name="truth" units="N.m" invalid="[NaN]">True moment about the body FRD axes x, y, z, if known. If unknown, NaN in every element.</field>
    </message>
    <message id="42501" name="EULERFL_CONTROL">
      <description>What the Euler-angle feedback-linearizing controller computed in one control tick: its filtered reference, the desired angles, the composite error and the paper's inputs u1..u4. Lets a ground station rebuild the paper's figures from telemetry alone.</description>
      <field type="uint64_t" name="time_usec" units="us">Timestamp of the control tick (in lockstep the simulator's time).</field>
      <field type="float[3]" name="ref_p_ned" units="m">Filtered reference position (output of H_f), NED.</field>
      <field type="float" name="ref_yaw" units="rad">Filtered reference yaw psi_d.</field>
      <field type="float[3]" name="ypr_desired" units="rad">Desired [psi_d, theta_d, phi_d] (yaw, pitch, roll) the controller tracks.</field>
      <field type="float[3]" name="s" units="rad/s">Composite tracking error s = e_dot + lambda e of the angles [psi, theta, phi].</field>
      <field type="float[4]" name="u">Controller output: u1 total thrust (N), u2 = tau_x/d (N), u3 = tau_y/d (N), u4 = tau_z (N.m).</field>
      <field type="float[3]" name="p_obs_ned" units="m">Autopilot's position belief: x, y from the open-loop observer, z from the altitude estimate, NED.</field>
    </message>
    <message id="42502" name="SIM_CLOCK_CONSUMED">
      <description>Flow control of a lockstep simulation, from a ground station to the simulator: the sender has taken in the vehicle's streams up to time_usec, and asks the simulator not to run more than lead_usec ahead of that (in lockstep the pair otherwise runs as fast as it can, and a ground station that records every control tick falls behind, its receive buffer overflows and telemetry is lost). The simulator holds each frame past time_usec + lead_usec until a newer SIM_CLOCK_CONSUMED allows it, for at most a short wall-clock time per frame (the autopilot's sensor timeout must not expire); a sender silent for a few seconds of wall time no longer holds it back. lead_usec = 0 ends the flow control.</description>
      <field type="uint64_t" name="time_usec" units="us">The vehicle's time (the simulator's, in lockstep) up to which the sender has taken in the vehicle's streams.</field>
      <field type="uint32_t" name="lead_usec" units="us">How far past time_usec the simulator may run. 0: no flow control from this sender.</field>
    </message>
    <message id="42503" name="SIM_CLOCK_HOLD">
      <description>A hold of a lockstep simulation's clock (a pause, as a paused Gazebo world). From a ground station to the simulator, on the truth link: hold=1 asks that no frame stamped past time_usec be sent, for as long as the sender repeats this message (a sender silent for a few seconds of wall time no longer holds it); hold=0 releases it. While a frame is held this way the simulator sends its own HEARTBEAT to the autopilot every 0.1 s of wall time (the simulator is alive, its clock stands), and this message back to the ground station with hold=1 and time_usec the time of the last frame it sent: the clock the vehicle stands at. A ground station that holds the clock while it sets a flight up (parameters, arming, mode, the first setpoints) makes everything it sends arrive between the same two frames on every run.</description>
      <field type="uint64_t" name="time_usec" units="us">To the simulator: frames stamped past this are held. From the simulator: the time of the last frame sent (the clock stands there).</field>
      <field type="uint8_t" name="hold">1: hold (from the simulator: held), 0: release.</field>
    </message>
  </messages>
</mavlink>
