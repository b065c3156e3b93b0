/*
 * UART0 with a receive ring filled by the RX ISR (the packet parser runs in the main loop, section 1
 * of docs/serial_protocol.md) and a transmit ring drained by the UDRE ISR. Both ISRs are a few
 * microseconds long: shorter than the output ISR's wake-up lead, so they never move an edge.
 */
#include <avr/io.h>
#include <avr/interrupt.h>
#include <util/atomic.h>
#include "uart.h"

#define RX_SIZE 128u               /* power of two, >= 128 bytes (protocol section 1) */
#define TX_SIZE 128u               /* room for two STATUS packets (43 bytes each on the wire) */

static volatile uint8_t rx_buf[RX_SIZE];
static volatile uint8_t rx_head, rx_tail;
static volatile uint8_t tx_buf[TX_SIZE];
static volatile uint8_t tx_head, tx_tail;

void uart_init(void)
{
    UCSR0A = _BV(U2X0);      /* before UBRR0: simavr derives its byte time when UBRR0L is written */
    UBRR0 = 16;              /* 117647 baud with U2X0, +2.1 % from 115200 */
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);           /* 8N1 */
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
}

ISR(USART_RX_vect)
{
    uint8_t b = UDR0;
    uint8_t h = rx_head, nh = (uint8_t)((h + 1u) & (RX_SIZE - 1u));
    if (nh != rx_tail) {               /* full: the byte is lost, its packet fails the CRC */
        rx_buf[h] = b;
        rx_head = nh;
    }
}

ISR(USART_UDRE_vect)
{
    uint8_t t = tx_tail;
    if (t != tx_head) {
        UDR0 = tx_buf[t];
        tx_tail = t = (uint8_t)((t + 1u) & (TX_SIZE - 1u));
    }
    if (t == tx_head)
        UCSR0B &= (uint8_t)~_BV(UDRIE0);
}

uint8_t uart_rx_pending(void)
{
    return rx_head != rx_tail;
}

int16_t uart_getc(void)
{
    uint8_t t = rx_tail;
    if (t == rx_head)
        return -1;
    uint8_t b = rx_buf[t];
    rx_tail = (uint8_t)((t + 1u) & (RX_SIZE - 1u));
    return b;
}

uint8_t uart_write(const uint8_t *data, uint8_t len)
{
    uint8_t used = (uint8_t)((tx_head - tx_tail) & (TX_SIZE - 1u));
    if ((uint16_t)used + len > TX_SIZE - 1u)
        return 0;
    uint8_t h = tx_head;
    for (uint8_t i = 0; i < len; i++) {
        tx_buf[h] = data[i];
        h = (uint8_t)((h + 1u) & (TX_SIZE - 1u));
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        tx_head = h;
        UCSR0B |= _BV(UDRIE0);
    }
    return 1;
}
