function bytes = heli_pack(seq, flags, t, meas, imu, ref)
%HELI_PACK  The helilab rig measurement datagram (version 1), 152 bytes.
%   bytes = heli_pack(seq, flags, t, meas, imu, ref) returns uint8(1, 152):
%   magic 'HELI' (uint32 0x494C4548), version 1 (uint16), kind 1 (uint16),
%   seq (uint32), flags (uint32), t (double, s), meas (6 doubles: p, p_dot,
%   e, e_dot, lambda, lambda_dot in rad and rad/s), imu (6 doubles: gyro x y z
%   rad/s, accelerometer x y z m/s^2), ref (4 doubles: p_ref, e_dot_ref,
%   lambda_ref, e_ref), all little-endian with no padding. The layout table
%   is in docs/rig-bridge.md; heli_packet_selftest checks these bytes
%   against matlab/heli_packet_vector.txt, which Python writes.
%
%   Flags: 1 ARMED, 2 IMU_VALID, 4 WATCHDOG, 8 MISSED, 16 RESET.
%   Usable in a MATLAB Function block (fixed sizes, no dynamic memory).
    meas = double(meas(:)');
    imu = double(imu(:)');
    ref = double(ref(:)');
    if numel(meas) ~= 6 || numel(imu) ~= 6 || numel(ref) ~= 4
        error('heli_pack:size', 'meas and imu need 6 values, ref 4 (got %d, %d, %d)', ...
              numel(meas), numel(imu), numel(ref));
    end
    bytes = zeros(1, 152, 'uint8');
    bytes(1:4) = le(uint32(1229735240));
    bytes(5:6) = le(uint16(1));
    bytes(7:8) = le(uint16(1));
    bytes(9:12) = le(uint32(seq));
    bytes(13:16) = le(uint32(flags));
    bytes(17:24) = le(double(t));
    bytes(25:152) = le([meas imu ref]);  % 16 doubles at byte offsets 24 ... 144
end

function b = le(x)
%LE  The bytes of x in little-endian order, whatever the host's order.
    [~, ~, endian] = computer;
    if endian == 'B'
        x = swapbytes(x);
    end
    b = typecast(x, 'uint8');
end
