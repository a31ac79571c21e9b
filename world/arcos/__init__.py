"""Client, fake server and packet codec for the Pioneer ARCOS protocol (design/PIONEER.md section 4)."""

from world.arcos.client import ArcosLink, FdTransport, RobotId, SerialTransport, SocketTransport, Transport
from world.arcos.packet import ArcosError, PacketReader, checksum, encode_command, encode_packet, encode_vel2
from world.arcos.server import ArcosServer, DiffDriveModel, ServerSession
from world.arcos.sip import OdometryUnwrapper, Sip, decode_sip, encode_sip, odom_update

__all__ = [
    "ArcosError",
    "ArcosLink",
    "ArcosServer",
    "DiffDriveModel",
    "FdTransport",
    "OdometryUnwrapper",
    "PacketReader",
    "RobotId",
    "SerialTransport",
    "ServerSession",
    "Sip",
    "SocketTransport",
    "Transport",
    "checksum",
    "decode_sip",
    "encode_command",
    "encode_packet",
    "encode_sip",
    "encode_vel2",
    "odom_update",
]
