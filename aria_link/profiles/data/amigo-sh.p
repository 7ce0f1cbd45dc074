;SectionFlags for: 
Section General settings
; Robot parameters for the amigo-sh (written for aria_link; values as documented for ARIA)
Class Pioneer                  ; general type of robot
Subclass amigo-sh               ; specific type of robot
RobotRadius 180            ; radius in mm
RobotDiagonal 120         ; half-height to diagonal of octagon
RobotWidth 279             ; width in mm
RobotLength 330            ; length in mm of the whole robot
RobotLengthFront 160       ; length in mm to the front of the robot
RobotLengthRear 170        ; length in mm to the rear of the robot
Holonomic true            ; turns in own radius
MaxRVelocity 300          ; absolute maximum degrees / sec
MaxVelocity 1000            ; absolute maximum mm / sec
MaxLatVelocity 0          ; absolute lateral maximum mm / sec
HasMoveCommand true       ; has built in move command
RequestIOPackets false    ; automatically request IO packets
RequestEncoderPackets false ; automatically request encoder packets
SwitchToBaudRate 38400    ; switch to this baud if non-0 and supported on robot

Section Conversion factors
AngleConvFactor 0.00153   ; radians per angular unit (2PI/4096, rounded)
DistConvFactor 1.0        ; multiplier to mm from robot units
VelConvFactor 1.0         ; multiplier to mm/sec from robot units
RangeConvFactor 1         ; multiplier to mm from sonar units
DiffConvFactor 0.011        ; ratio of angular velocity to wheel velocity difference
Vel2Divisor 20            ; divisor for VEL2 commands
GyroScaler 1.626          ; scaling factor for gyro readings

Section Accessories the robot has
TableSensingIR false      ; if robot has upwards facing table sensing IR
NewTableSensingIR false   ; if table sensing IR are sent in IO packet
FrontBumpers false        ; if robot has a front bump ring
NumFrontBumpers 5         ; number of front bumpers on the robot
RearBumpers false         ; if the robot has a rear bump ring
NumRearBumpers 5          ; number of rear bumpers on the robot

Section IR parameters
IRNum 0                   ; number of IRs on the robot

Section Movement control parameters
;  if these are 0 the parameters from robot flash will be used, otherwise these
;  values will be used
SettableVelMaxes true     ; if TransVelMax and RotVelMax can be set
TransVelMax 0             ; maximum desired translational velocity for the robot
RotVelMax 0               ; maximum desired rotational velocity for the robot
SettableAccsDecs true     ; if the accel and decel parameters can be set
TransAccel 0              ; translational acceleration
TransDecel 0              ; translational deceleration
RotAccel 0                ; rotational acceleration
RotDecel 0                ; rotational deceleration
HasLatVel false           ; if the robot has lateral velocity

Section Sonar parameters
SonarNum 8            ; number of sonars on the robot
;  SonarUnit <sonarNumber> <x position, mm> <y position, mm> <heading of disc, degrees>
SonarUnit 0 70 100 90
SonarUnit 1 125 75 41
SonarUnit 2 144 30 15
SonarUnit 3 144 -30 -15
SonarUnit 4 120 -75 -41
SonarUnit 5 70 -100 -90
SonarUnit 6 -146 -58 -145
SonarUnit 7 -146 58 145
