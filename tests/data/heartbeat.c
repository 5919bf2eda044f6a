/* Packs one HEARTBEAT with the generated MAVLink 2 headers and prints the wire bytes as hex. */
#include <stdio.h>
#include "common/mavlink.h"

int main(void)
{
    mavlink_message_t msg;
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    mavlink_msg_heartbeat_pack(1, 191, &msg, MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0,
                               MAV_STATE_ACTIVE);
    uint16_t n = mavlink_msg_to_send_buffer(buf, &msg);
    for (uint16_t i = 0; i < n; i++)
        printf("%02x", buf[i]);
    printf("\n");
    return 0;
}
