<?xml version="1.0"?>
<mavlink>
  <!-- Project dialect of the eulerfl SITL stack: MAVLink common plus one message.            -->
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
  </messages>
</mavlink>
